"""The ``devigrasp`` command line.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``main(args) -> int``; this file only wires them. The library never parses ``sys.argv``:
``main(argv)`` takes the argument list, so tests call it directly.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys


COMMANDS = {
    "objects": ("devigrasp.cli.commands:objects", "list the object library"),
    "scene": ("devigrasp.cli.commands:scene", "build one scene and write overview, mask and depth PNGs"),
    "perf": ("devigrasp.cli.perf", "micro-benchmarks of the hot paths (medians) as JSON"),
    "control-check": ("devigrasp.cli.control_check", "whole-body controller scenarios in PyBullet"),
    "bench": ("devigrasp.bench.cli:bench", "run DeViGrasp-Bench episodes (resumable) and write the tables"),
    "report": ("devigrasp.bench.cli:report", "summary, tables and plots of a bench results folder"),
    "replay": ("devigrasp.bench.replay", "run one recorded episode again and print it step by step"),
    "train": ("devigrasp.training.trainer", "train the learned teacher (BC/DAgger + PPO) or student (DAgger)"),
    "frames": ("devigrasp.cli.frames", "record degraded camera frames with the true object pose (.npz)"),
    "record-measurements": ("devigrasp.cli.measurements",
                            "record per-view pose measurements with the true object pose (.npz), for devigrasp train tma"),
}


class _Command:
    """A subcommand given by its module (``pkg.mod``) or a namespace in it (``pkg.mod:name``)."""

    def __init__(self, path: str):
        module, _, attr = path.partition(":")
        self.module, self.attr = module, attr

    def load(self):
        mod = importlib.import_module(self.module)
        return getattr(mod, self.attr) if self.attr else mod


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    parser = argparse.ArgumentParser(prog="devigrasp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    loaded = {}
    for name, (path, help_text) in COMMANDS.items():
        command = _Command(path)
        try:
            cmd = command.load()
        except ModuleNotFoundError as exc:
            if exc.name != command.module:
                raise
            continue  # a command whose module is not part of this checkout yet
        p = sub.add_parser(name, help=help_text, description=help_text)
        cmd.add_arguments(p)
        loaded[name] = cmd
    return parser, loaded


def main(argv: list[str] | None = None) -> int:
    parser, commands = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if not args.command:
        parser.print_help()
        return 2
    try:
        return int(commands[args.command].main(args) or 0)
    except BrokenPipeError:  # `devigrasp objects | head`: the reader left, not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, KeyError, FileNotFoundError) as exc:  # bad input: a clear message, no traceback
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"devigrasp {args.command}: error: {msg}", file=sys.stderr)
        return 2

