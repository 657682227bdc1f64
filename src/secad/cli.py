"""The single `secad` command: the list of command modules.

Each module in COMMAND_MODULES may expose ``register(subparsers)`` and
``register_bench(bench_subparsers)`` for `secad bench <name>`. Handlers import their heavy
dependencies lazily, and the stages' config dataclasses live in modules of their own
(secad.cad.convert_config, secad.pipeline.field_mesh_config, secad.eval.keys), so that building the
parser, `--help` and a flag's error import no torch, OpenCascade or trimesh.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from secad import __version__
from secad.allocator import configure_allocator
from secad.errors import SecadError

COMMAND_MODULES = (
    "secad.data.commands",
    "secad.train.commands",
    "secad.pipeline.commands",
    "secad.pipeline.image_commands",
    "secad.eval.commands",
)


def build_parser() -> argparse.ArgumentParser:
    """The `secad` argument parser with every command module's sub-commands."""
    parser = argparse.ArgumentParser(
        prog="secad",
        description="Reverse-engineer a mesh or voxel model into an editable sketch-extrude CAD model.",
    )
    parser.add_argument("--version", action="version", version=f"secad {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    bench = subparsers.add_parser("bench", help="speed and quality benchmarks")
    bench_subparsers = bench.add_subparsers(dest="bench_command", metavar="BENCHMARK")
    bench.set_defaults(handler=lambda args: _missing_subcommand(bench))
    for module_name in COMMAND_MODULES:
        module = importlib.import_module(module_name)
        if hasattr(module, "register"):
            module.register(subparsers)
        if hasattr(module, "register_bench"):
            module.register_bench(bench_subparsers)
    return parser


def _missing_subcommand(parser: argparse.ArgumentParser) -> int:
    parser.print_help(sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Run `secad` with `argv`; returns the exit status (errors as one line, not a traceback)."""
    from secad.pipeline import bounded

    # A fresh process (the `secad` command) has imported no torch yet and so run none of its parallel
    # work: its workers may be forked from it. Called from a program that has, they are spawned.
    bounded.fork_safe = "torch" not in sys.modules
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        configure_allocator()  # malloc reuses freed activations (secad.allocator); $SECAD_MALLOC overrides
        return int(handler(args) or 0)
    except SecadError as error:
        print(f"secad: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("secad: interrupted", file=sys.stderr)
        return 130
