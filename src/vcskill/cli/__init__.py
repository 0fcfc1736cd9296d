"""The ``vcskill`` command line: train | evaluate | reproduce | render | serve-sim.

Each subcommand is a module with two functions, ``add_arguments(parser)`` and ``run(args) -> exit
code``; those modules import their heavy dependencies (torch, SB3, MuJoCo) inside ``run``, so
``vcskill --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys

from vcskill.cli import evaluate, render, reproduce, serve_sim, train
from vcskill.errors import UsageError  # re-exported: subcommands raise it for bad input

# subcommand -> (module, help line)
COMMANDS = {
    "train": (train, "learn an insertion policy (DDPG, DDPG-MGE, DDPG-ImR, TD3, SAC ...)"),
    "evaluate": (evaluate, "deterministic evaluation of a trained run over initial angles, both signs"),
    "reproduce": (reproduce, "reproduce the paper's Table I, Fig. 4, Table II, Fig. 5"),
    "render": (render, "draw the env (PNG frames and a GIF) under a baseline or a trained run"),
    "serve-sim": (serve_sim, "serve the simulator over the robot socket protocol"),
}


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    parser = argparse.ArgumentParser(
        prog="vcskill",
        description=(
            "vcskill learns variable-compliance peg-in-hole insertion skills fast and safely: "
            "a Cartesian stiffness controller in MuJoCo, LPPR overload recovery, the KLMF local model "
            "and model-guided exploration for DDPG (Ren, Dong, Wu, Chen)."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = {}
    for name, (module, help_line) in COMMANDS.items():
        command = sub.add_parser(name, help=help_line, description=module.__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(command)
        modules[name] = module
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    parser, modules = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(modules[args.command].run(args) or 0)
    except (UsageError, FileNotFoundError) as exc:  # bad input; internal failures keep their traceback
        print(f"vcskill {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"vcskill {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
