"""``python -m harvest_bringup demo|experiment|run-tree|report``: the bring-up commands without the ``harvest`` entry
points (the same functions ``harvest demo`` / ``harvest experiment`` / ``harvest run-tree`` call)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harvest_core.cli import setup_logging

from .cli import register_demo, register_experiment, register_run_tree, report


def main(argv: list[str] | None = None) -> int:
    setup_logging()
    parser = argparse.ArgumentParser(prog="python -m harvest_bringup")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for register in (register_demo, register_experiment, register_run_tree):
        register(sub)
    rp = sub.add_parser("report", help="re-make results.md/json of a run from its trials.jsonl")
    rp.add_argument("run_dir", type=Path)
    rp.set_defaults(func=lambda a: print(report(a.run_dir)) or 0)
    from harvest_core.cli import run_parser

    return run_parser(parser, argv)


if __name__ == "__main__":
    sys.exit(main())
