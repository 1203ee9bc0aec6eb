"""``python -m harvest_record COMMAND``: the record commands without the ``harvest`` entry points (the same
functions ``harvest record`` / ``harvest foxglove`` / ... call), for a checkout whose entry points are stale."""

from __future__ import annotations

import argparse
import sys

from harvest_core.cli import setup_logging

from .cli import (
    register_foxglove,
    register_mcap_info,
    register_mcap_recover,
    register_record,
    register_reinfer,
    register_replay,
)


def main(argv: list[str] | None = None) -> int:
    setup_logging()
    parser = argparse.ArgumentParser(prog="python -m harvest_record")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for register in (register_record, register_replay, register_reinfer, register_mcap_info, register_mcap_recover,
                     register_foxglove):  # fmt: skip
        register(sub)
    from harvest_core.cli import run_parser

    return run_parser(parser, argv)


if __name__ == "__main__":
    sys.exit(main())
