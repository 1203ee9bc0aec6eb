"""``python -m harvest_perception.train {train,export,eval,arch}``: the same commands as ``harvest ...``."""

from __future__ import annotations

import argparse
import sys

from harvest_perception.train.cli import (
    register_arch,
    register_eval,
    register_export,
    register_model_card,
    register_train,
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m harvest_perception.train", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for register in (register_train, register_export, register_eval, register_arch, register_model_card):
        register(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
