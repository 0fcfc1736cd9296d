"""Draw the env under a scripted controller: one PNG per step and a contact sheet.

Example: ``vcskill render --controller heuristic --angle 6 --out runs/render`` writes
``step_000.png`` ... and ``sheet.png`` (a few frames side by side, as in the README).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from vcskill.errors import UsageError

CONTROLLERS = ("heuristic", "push")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controller", choices=CONTROLLERS, default="heuristic",
                        help="lift-and-rotate heuristic or constant-stiffness pure push (default: heuristic)")
    parser.add_argument("--angle", type=float, default=6.0, help="initial tilt e_w in degrees (default: 6)")
    parser.add_argument("--offset", type=float, default=0.3, help="lateral hole offset in mm (default: 0.3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=4, help="frames on the contact sheet (default: 4)")
    parser.add_argument("--out", type=Path, default=Path("runs/render"), help="output folder")


def run(args: argparse.Namespace) -> int:
    import matplotlib.pyplot as plt

    from vcskill.controllers import PurePushController, RecoveryHeuristic
    from vcskill.env import PegInHoleEnv

    if args.frames < 1:
        raise UsageError("--frames must be at least 1")
    env = PegInHoleEnv(render_mode="rgb_array")
    controller = RecoveryHeuristic(env.task) if args.controller == "heuristic" else PurePushController(env.task)
    obs, info = env.reset(seed=args.seed, options={"angle_deg": args.angle, "offset_mm": args.offset})
    controller.reset()
    args.out.mkdir(parents=True, exist_ok=True)
    frames = [env.render()]
    while True:
        obs, _, terminated, truncated, info = env.step(env.encode_action(controller.act(obs, info)))
        frames.append(env.render())
        if terminated or truncated:
            break
    for i, frame in enumerate(frames):
        plt.imsave(args.out / f"step_{i:03d}.png", frame)
    picks = np.unique(np.linspace(0, len(frames) - 1, args.frames).round().astype(int))
    sheet = np.concatenate([frames[i] for i in picks], axis=0)
    plt.imsave(args.out / "sheet.png", sheet)
    outcome = "success" if info["success"] else ("overload" if info["overload"] else "no success")
    print(f"{len(frames) - 1} steps, {outcome}, depth {info['depth_mm']:.2f} mm")
    print(f"frames: {args.out}/step_*.png   contact sheet: {args.out / 'sheet.png'}")
    return 0
