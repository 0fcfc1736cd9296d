"""The ``vcskill`` command line: train | evaluate | reproduce | render | serve-sim.

Each subsystem owns its subcommand through two functions, ``add_arguments(parser)`` and
``run(args) -> exit code``, imported lazily so ``vcskill --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from vcskill.errors import UsageError  # re-exported: subcommands raise it for bad input

# subcommand -> (module, help line)
COMMANDS = {
    "train": ("vcskill.agents.commands", "learn an insertion policy (DDPG, DDPG-MGE, DDPG-ImR, TD3, SAC ...)"),
    "evaluate": ("vcskill.agents.evaluate", "deterministic evaluation of a trained run over initial angles"),
    "reproduce": ("vcskill.experiments.commands", "reproduce the paper's Table I, Fig. 4, Table II, Fig. 5"),
    "render": ("vcskill.render_command", "draw the env (a PNG per step) under a scripted controller"),
    "serve-sim": ("vcskill.bridge.commands", "serve the simulator over the robot socket protocol"),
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
    for name, (module_name, help_line) in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name and module_name.startswith(exc.name):
                continue  # subsystem not installed in this build
            raise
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
