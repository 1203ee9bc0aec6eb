"""``python -m harvest_harvester [run|start|pause|resume|stop|status] ...``: the service and its control without the
``harvest`` entry points (the same functions ``harvest run harvester`` and ``harvest harvester`` call)."""

from __future__ import annotations

import argparse
import sys

from harvest_core.cli import setup_logging


def main(argv: list[str] | None = None) -> int:
    setup_logging()
    from harvest_core.cli import _run_handler, add_common_service_args, run_parser
    from harvest_core.config import add_config_arguments

    from .cli import add_control_commands
    from .service import SPEC

    parser = argparse.ArgumentParser(prog="python -m harvest_harvester")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    rp = sub.add_parser("run", help=SPEC.description)
    add_common_service_args(rp)
    add_config_arguments(rp, SPEC.config_type, SPEC.flag_aliases)
    rp.set_defaults(func=_run_handler, spec=SPEC)
    add_control_commands(sub)
    return run_parser(parser, argv)


if __name__ == "__main__":
    sys.exit(main())
