"""Train an insertion policy: DDPG, DDPG-MGE (Algorithm 1), DDPG-ImR, TD3, SAC and their MGE/ImR variants.

Writes into --out DIR: config.toml, episodes.csv (one row per episode: return, length, success,
overloads, LPPR events, action source ...), tensorboard/, checkpoints/ (every K episodes, atomic),
and at the end policy.zip (SB3, with the run's config), learning_curve.png, lppr_events.json and
summary.json. An interrupted run continues with --resume DIR to the same result as an
uninterrupted one.

examples:
  vcskill train --method mge --episodes 110 --seed 0 --out runs/mge-0
  vcskill train --config sweep.toml --seed 3 --out runs/ddpg-3
  vcskill train --resume runs/mge-0
  vcskill train --method mge --out runs/dry --task friction=0.6 --task hole_offset_range_mm=1
  vcskill train --method mge --env vcskill/PegInHole3D-v0 --episodes 30 --out runs/mge3d-0
"""

from __future__ import annotations

import argparse
import sys

from vcskill.agents.config import METHODS, PRESET_HELP
from vcskill.errors import UsageError

#: TrainConfig fields settable from the command line: flag dest -> (group or "", field)
_OVERRIDES = {"method": ("", "method"), "episodes": ("", "episodes"), "seed": ("", "seed"),
              "eval_every": ("run", "eval_every"), "checkpoint_every": ("run", "checkpoint_every"),
              "mge_episodes": ("guide", "episodes"), "robot": ("", "robot")}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--method", choices=list(METHODS), help="learning method (default: from --config)")
    parser.add_argument("--episodes", type=int, metavar="M", help="training episodes (paper: 110)")
    parser.add_argument("--seed", type=int, metavar="S", help="random seed (default 0)")
    parser.add_argument("--out", metavar="DIR", help="new (or empty) folder for the run")
    parser.add_argument("--config", metavar="FILE.toml", help="TrainConfig fields; a [task] table for the task")
    parser.add_argument("--resume", metavar="DIR", help="continue the run in DIR (--episodes may extend it)")
    parser.add_argument("--eval-every", type=int, metavar="N",
                        help="deterministic evaluation every N episodes (default 5; the actor freeze and the "
                             "best-policy delivery act on it, so 0 needs both off in a --config [run] table)")
    parser.add_argument("--checkpoint-every", type=int, metavar="K", help="checkpoint every K episodes (default 10)")
    parser.add_argument("--mge-episodes", type=int, metavar="I",
                        help="episodes driven by the guide (MGE; default: the preset's — 10, cell 5, robust 20)")
    parser.add_argument("--robot", metavar="tcp://HOST:PORT",
                        help="train on a robot behind the socket bridge (e.g. `vcskill serve-sim`), not in-process")
    parser.add_argument("--token", help="the robot's access token (default: $VCSKILL_ROBOT_TOKEN; never saved)")
    parser.add_argument("--preset", choices=list(PRESET_HELP), metavar="NAME",
                        help="the recipe the run starts from (default: 'default'); --config fields go over it. "
                             + "; ".join(f"'{name}': {text}" for name, text in PRESET_HELP.items()).replace("%", "%%")
                             + ". Every departure and its measurement: docs/agents.md")
    parser.add_argument("--task", action="append", default=[], metavar="FIELD=VALUE",
                        help="train on your cell: set a TaskConfig field (repeatable, TOML value, over --config "
                             "and --preset; docs/task.md lists the fields), e.g. friction=0.6")
    parser.add_argument("--env", metavar="ID",
                        help="train on a registered vcskill env (default vcskill/PegInHole2D-v0; "
                             "vcskill/PegInHole3D-v0 and vcskill/RoundPegInHole3D-v0 are the 3D square and round "
                             "pegs): sets the task's dofs and shape, and its cell's defaults under --config and "
                             "--task (the square peg's stall escape, stall_escape_after=3; =0 turns it off)")
    parser.add_argument("--no-tensorboard", action="store_true", help="do not write TensorBoard events")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    if args.token:
        import os

        from vcskill.bridge.protocol import TOKEN_ENV_VAR

        os.environ[TOKEN_ENV_VAR] = args.token  # read by the remote env, kept out of the run's config
    if args.resume:
        given = [f"--{name.replace('_', '-')}" for name in ("method", "seed", "out", "config", "preset", "eval_every",
                                                             "checkpoint_every", "mge_episodes", "robot", "env")
                 if getattr(args, name) is not None] + (["--no-tensorboard"] if args.no_tensorboard else []) + (
                 ["--task"] if args.task else [])
        if given:
            raise UsageError(f"--resume continues a run with its own config; only --episodes may be given "
                             f"(got {' '.join(given)})")
        from vcskill.agents.training import resume

        result = _guard(lambda: resume(args.resume, episodes=args.episodes, progress=not args.quiet), args.resume)
    else:
        if not args.out:
            raise UsageError("--out DIR is required (or --resume DIR)")
        config = _config_from(args)
        from vcskill.agents.training import train

        result = _guard(lambda: train(config, args.out, progress=not args.quiet), args.out)
    _report(result)
    return 0


def _config_from(args):
    from vcskill.agents.config import TrainConfig, load_config, merge_changes

    changes: dict = {}
    for dest, (group, name) in _OVERRIDES.items():
        if getattr(args, dest) is not None:
            (changes.setdefault(group, {}) if group else changes)[name] = getattr(args, dest)
    if args.no_tensorboard:
        changes.setdefault("run", {})["tensorboard"] = False
    cell = {}  # the env id's cell defaults: over the preset, under --config and --task
    if args.env:
        from vcskill.registration import env_defaults, env_defining_fields

        try:
            changes["task"], cell = env_defining_fields(args.env), {"task": env_defaults(args.env)}
        except ValueError as exc:
            raise UsageError(f"--env: {exc}") from None
    if args.task:
        from vcskill.cli.evaluate import parse_task_changes

        changes["task"] = changes.get("task", {}) | parse_task_changes(args.task)
    if args.config:
        return load_config(args.config, preset=args.preset, changes=changes, defaults=cell)
    if "method" not in changes:
        raise UsageError("--method is required (or a --config file that sets method)")
    return TrainConfig.from_preset(args.preset or "default", merge_changes(cell, changes))


def _guard(job, run_dir):
    try:
        return job()
    except KeyboardInterrupt:
        print(f"vcskill train: interrupted; continue from the latest checkpoint with: "
              f"vcskill train --resume {run_dir}", file=sys.stderr)
        raise


def _report(result) -> None:
    from vcskill.agents.callbacks import EVAL_STARTS

    config, out = result.config, result.out_dir
    records = result.records
    steps = records[-1].total_steps if records else 0
    rolling = result.episodes_to_90_rolling
    print(f"vcskill train: {config.method}, seed {config.seed}: {len(records)} episodes, {steps} steps, "
          f"{sum(r.success for r in records)} successes, {sum(r.overloads for r in records)} overloads; "
          f"90 % rolling success (window 10) {'at episode ' + str(rolling) if rolling else 'not reached'}; "
          f"{result.wall_time_s:.0f} s")
    if result.episodes_to_90_eval is not None or config.run.eval_every:
        ev = result.episodes_to_90_eval
        evaluated = [r for r in records if r.eval_success is not None]
        last = (f"; last: {evaluated[-1].eval_success:.0%} after episode {evaluated[-1].episode}, "
                f"best: {max(r.eval_success for r in evaluated):.0%}") if evaluated else ""
        print(f"  deterministic evaluation ({EVAL_STARTS} fixed starts): 90 % "
              f"{'at episode ' + str(ev) if ev else 'not reached'}{last}")
    if result.policy_path:
        best = result.extra.get("policy_episode")
        chosen = (f" (the best evaluation: {result.extra['policy_eval_success']:.0%} after episode {best}; the last "
                  f"policy is final_policy.zip)") if best is not None else ""
        print(f"  policy:          {result.policy_path}{chosen}")
    print(f"  log:             {result.log_path}")
    if result.curve_path:
        print(f"  learning curve:  {result.curve_path}")
    if config.run.tensorboard:
        print(f"  tensorboard:     tensorboard --logdir {out / 'tensorboard'}")
    if result.policy_path:
        print(f"  evaluate:        vcskill evaluate {out} --angles 0:9 --trials 10")
