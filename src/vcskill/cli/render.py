"""Draw the env under any controller: a PNG per step, a contact sheet and an animated GIF.

The controller is a baseline (--controller heuristic | push | mpc | spiral | search) or a trained
run (RUN, a folder written by `vcskill train` or its policy.zip, acting deterministically) — the
way one "enjoys" a trained agent. Writes into --out: step_000.png ..., sheet.png (a few frames side by
side) and episode.gif.

examples:
  vcskill render --controller heuristic --angle 6 --frames 3 --out runs/render
  vcskill render --controller spiral --angle 3 --offset 1.5 --out runs/render-spiral
  vcskill render runs/mge-0 --angle -2 --out runs/render-mge
  vcskill render runs/mge3d-0 --angle 2 --out runs/render-mge3d    (a run trained on a 3D env: a 3D view)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from vcskill.errors import UsageError

CONTROLLERS = {"heuristic": "recovery heuristic", "push": "constant-stiffness push", "mpc": "pure MPC (KLMF)",
               "spiral": "spiral", "search": "search guide + MPC"}
GIF_FRAME_MS = 250


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", metavar="RUN", nargs="?",
                        help="a trained run folder (or its policy.zip) to draw; omit for --controller")
    parser.add_argument("--controller", choices=list(CONTROLLERS), default="heuristic",
                        help="baseline when no RUN is given: lift-and-rotate heuristic, constant-stiffness push, "
                             "the pure MPC on KLMF, the spiral search for a hole that is off, or MGE's search "
                             "guide before the MPC (default: heuristic)")
    parser.add_argument("--angle", type=float, default=6.0, help="initial tilt e_w in degrees, signed (default: 6)")
    parser.add_argument("--offset", type=float, default=0.3, help="lateral hole offset in mm (default: 0.3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=4, help="frames on the contact sheet (default: 4)")
    parser.add_argument("--out", type=Path, default=Path("runs/render"), help="output folder")


def contact_sheet(frames: list[np.ndarray], count: int) -> np.ndarray:
    """``count`` frames evenly picked from the episode, side by side (first and last included)."""
    picks = np.unique(np.linspace(0, len(frames) - 1, count).round().astype(int))
    return np.concatenate([frames[i] for i in picks], axis=1)


def write_gif(path: Path, frames: list[np.ndarray], frame_ms: int = GIF_FRAME_MS) -> None:
    from PIL import Image

    from vcskill.files import atomic_write_with

    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    atomic_write_with(path, lambda tmp: images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                                                        duration=frame_ms, loop=0), suffix=".gif")


def _controller(args, env):
    if args.run is None:
        from vcskill.experiments.baselines import make_baseline

        return make_baseline(CONTROLLERS[args.controller], env.task), args.controller
    from vcskill.agents.policy import load_policy
    from vcskill.rollout import PolicyController

    policy = load_policy(args.run)
    return PolicyController(policy.act), f"{policy.config.method} (seed {policy.config.seed})"


def run(args: argparse.Namespace) -> int:
    import matplotlib.pyplot as plt

    from vcskill.env import PegInHoleEnv
    from vcskill.rollout import Start, rollout

    if args.frames < 1:
        raise UsageError("--frames must be at least 1")
    task = None
    if args.run is not None:  # the run's own task: planar or a 3D cell (TaskConfig.dofs)
        from vcskill.agents.policy import load_policy

        task = load_policy(args.run).config.task
    env = PegInHoleEnv(task, render_mode="rgb_array")
    if task is not None and task.dofs == "spatial" and args.run is None:
        raise UsageError("the baseline controllers are planar; render a run trained on a 3D env")
    if not abs(args.angle) < env.task.workspace_angle_deg:
        raise UsageError(f"--angle must lie inside ±{env.task.workspace_angle_deg}°, got {args.angle}")
    controller, label = _controller(args, env)
    frames: list[np.ndarray] = []

    class Filmed:
        """The controller, with a frame before each of its actions."""

        def reset(self) -> None:
            controller.reset()

        def act(self, obs, info):
            frames.append(env.render())
            return controller.act(obs, info)

    spatial = env.task.dofs == "spatial"  # a 3D start: the tilt toward +x, the offset along x
    start = Start(args.angle, args.offset, 0.0, 0.0, 0.0 if env.task.shape == "square" else None) if spatial \
        else Start(args.angle, args.offset)
    outcome = rollout(env, Filmed(), start, seed=args.seed)
    frames.append(env.render())
    args.out.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(frames):
        plt.imsave(args.out / f"step_{i:03d}.png", frame)
    plt.imsave(args.out / "sheet.png", contact_sheet(frames, args.frames))
    write_gif(args.out / "episode.gif", frames)
    print(f"{label} from {args.angle:g}°: {outcome.steps} steps, {outcome.ending.value}, "
          f"depth {outcome.depth_mm:.2f} mm")
    print(f"frames: {args.out}/step_*.png   contact sheet: {args.out / 'sheet.png'}   film: "
          f"{args.out / 'episode.gif'}")
    return 0
