"""The ``harvest`` command line.

Core's own subcommands (router, status, streams, topics, hz, echo, launch) are registered here; the other
packages' come from the installed distributions through entry points (``harvest.commands``), services for
``harvest run`` from ``harvest.services``, so an edge device with only perception installed has only what it
can run.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable
from importlib.metadata import entry_points

from . import __version__
from .config import LOG_LEVELS, add_config_arguments, load_config, overrides_from_flags, to_toml
from .errors import ConfigError, HarvestError
from .service import ServiceSpec, run_service
from .session import add_zenoh_arguments, settings_from_args
from .zenoh_errors import strip_source_paths

log = logging.getLogger("harvest")


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname).1s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )


def discover_services() -> dict[str, ServiceSpec]:
    specs: dict[str, ServiceSpec] = {}
    for ep in entry_points(group="harvest.services"):
        try:
            specs[ep.name] = ep.load()
        except ImportError as exc:  # a service whose deps are missing is simply not offered
            log.debug("service %s unavailable: %s", ep.name, exc)
    return specs


def _run_handler(args: argparse.Namespace) -> int:
    spec: ServiceSpec = args.spec
    overrides = list(args.set or [])
    if args.robot:
        overrides.append(f"robot_id={args.robot}")
    if args.log_level:
        overrides.append(f"log_level={args.log_level}")
    if spec.overrides_from_args is not None:
        overrides.extend(spec.overrides_from_args(args))
    overrides.extend(overrides_from_flags(args))
    try:
        config = load_config(spec.config_type, spec.name, args.config, overrides)
        config.zenoh = settings_from_args(args, config.zenoh)
    except ConfigError as exc:
        log.error("invalid configuration for %s: %s", spec.name, exc)
        return 2
    if args.print_config:
        print(to_toml(config, spec.name), end="")
        return 0
    logging.getLogger().setLevel(config.log_level)
    try:
        run_service(spec, config)
    except HarvestError as exc:
        log.error("%s failed to start: %s", spec.name, strip_source_paths(str(exc)))
        return 2
    return 0


def add_common_service_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("-c", "--config", metavar="FILE.toml", help="TOML config file (a [<service>] table or top level)")
    p.add_argument(
        "--set", action="append", metavar="FIELD=VALUE", help="override a config field, e.g. --set zenoh.mode=peer"
    )
    p.add_argument("--robot", help="robot id (key prefix harvest/<robot>/...)")
    p.add_argument("--log-level", choices=LOG_LEVELS)
    p.add_argument("--print-config", action="store_true", help="print the validated config as TOML and exit")
    add_zenoh_arguments(p)


def _register_run(sub: argparse._SubParsersAction) -> None:
    specs = discover_services()
    p = sub.add_parser(
        "run",
        help="run one service",
        description="Run one service in the foreground. Config precedence: defaults < --config TOML < "
        "HARVEST_<SERVICE>__<FIELD> env < flags. Installed services: " + (", ".join(sorted(specs)) or "none"),
    )
    services = p.add_subparsers(dest="service", metavar="SERVICE", required=True)
    for name, spec in sorted(specs.items()):
        sp = services.add_parser(name, help=spec.description, description=spec.description)
        add_common_service_args(sp)
        if spec.add_arguments is not None:
            spec.add_arguments(sp)
        add_config_arguments(sp, spec.config_type, spec.flag_aliases)
        sp.set_defaults(func=_run_handler, spec=spec)


def core_commands() -> list[Callable[[argparse._SubParsersAction], None]]:
    """Core's own subcommands, registered directly (not through entry points): they live beside this CLI, so a
    checkout whose installed entry points predate one still has it."""
    from .commands import (
        register_echo,
        register_estop,
        register_launch,
        register_logs,
        register_router,
        register_status,
        register_streams,
    )
    from .introspect import register_hz, register_topics

    return [register_router, register_status, register_streams, register_topics, register_hz, register_echo,
            register_launch, register_logs, register_estop]  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="harvest",
        description="Amodal Harvest: occlusion-robust robotic fruit harvesting as Zenoh services.",
    )
    parser.add_argument("--version", action="version", version=f"harvest {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _register_run(sub)
    for register_core in core_commands():
        register_core(sub)
    for ep in sorted(entry_points(group="harvest.commands"), key=lambda e: e.name):
        if ep.name in sub.choices:  # a core command still listed by an older install's entry points
            continue
        try:
            register = ep.load()
        except (ImportError, AttributeError) as exc:  # missing deps, or a stale install's entry point
            log.debug("command %s unavailable: %s", ep.name, exc)
            continue
        register(sub)
    return parser


def parse_args(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> argparse.Namespace:
    """Parse, letting a command whose flags need heavy imports build its full parser only when it runs: such a
    command registers a light stub with ``set_defaults(parse_later=FACTORY)``; its own arguments (``--help``
    too) are then parsed by ``FACTORY()``, so that `harvest --help` imports nothing heavy."""
    args, extra = parser.parse_known_args(argv)
    later = getattr(args, "parse_later", None)
    if later is None:
        if extra:
            parser.error("unrecognized arguments: " + " ".join(extra))
        return args
    full = later().parse_args(extra)
    full.func, full.command = args.func, args.command
    return full


def deferred_command(subparsers, name: str, help: str, factory, func) -> argparse.ArgumentParser:
    """Register ``name`` whose parser ``factory()`` (prog, description, flags) is built when it runs."""
    p = subparsers.add_parser(name, help=help, add_help=False, description=f"run `harvest {name} --help`")
    p.set_defaults(func=func, parse_later=factory)
    return p


def run_parser(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen command: a HarvestError is one logged line and exit 2, Ctrl-C exit 130.
    `harvest` and every package's `python -m` entry use it."""
    args = parse_args(parser, argv)
    try:
        return int(args.func(args) or 0)
    except HarvestError as exc:
        log.error("%s", strip_source_paths(str(exc)))  # Zenoh's errors carry its Rust source paths
        return 2
    except KeyboardInterrupt:
        return 130


def main(argv: list[str] | None = None) -> int:
    setup_logging()
    return run_parser(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
