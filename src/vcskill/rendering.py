"""A 2D picture of the cell: the whole scene, and a magnified view of the clearance.

The 0.04 mm clearance is invisible at the scale of a 23 mm peg, so the right panel zooms on the
hole's mouth at the wall nearest to the peg's lowest corner, where jamming happens.
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon, Rectangle  # noqa: E402

from vcskill.task import TaskConfig  # noqa: E402


def peg_outline(task: TaskConfig, pose_tip: np.ndarray, w: float, n_arc: int = 8) -> np.ndarray:
    """Outline of the peg in the plane [mm], shape (N, 2): box with filleted bottom corners."""
    d, r, L = task.peg_width_mm, task.fillet_mm, task.peg_length_mm
    pts = [(-d / 2, L)]
    for sign in (-1.0, 1.0):
        cx = sign * (d / 2 - r)
        start = math.pi if sign < 0 else 1.5 * math.pi
        angles = np.linspace(start, start + 0.5 * math.pi, n_arc)
        pts += [(cx + r * math.cos(a), r + r * math.sin(a)) for a in angles]
    pts.append((d / 2, L))
    local = np.array(pts)
    c, s = math.cos(w), math.sin(w)
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.asarray(pose_tip)[None, :]


def draw_frame(task: TaskConfig, robot, info: dict, size_px: tuple[int, int] = (960, 480)) -> np.ndarray:
    """RGB image (H, W, 3) uint8 of the current state."""
    tip_mm = robot.tip_position * 1e3
    w = float(robot.pose[2])
    offset = robot.hole_offset * 1e3
    D, H = task.hole_width_mm, task.hole_depth_mm
    wrench = np.asarray(info.get("wrench", np.zeros(3)), dtype=float)

    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(size_px[0] / 100, size_px[1] / 100), dpi=100)
    outline = peg_outline(task, tip_mm, w)
    for axis in (ax, zoom):
        for sign in (-1, 1):
            inner = offset + sign * D / 2
            axis.add_patch(Rectangle((inner if sign > 0 else inner - 60, -H - 5), 60, H + 5, color="0.55"))
        axis.add_patch(Rectangle((offset - D / 2, -H - 5), D, 5, color="0.55"))
        axis.add_patch(Polygon(outline, closed=True, facecolor="tab:blue", edgecolor="navy", alpha=0.85))
        axis.set_aspect("equal")

    ax.set_xlim(offset - 30, offset + 30)
    ax.set_ylim(-H - 6, task.peg_length_mm * 0.6)
    # the wrench the robot exerts, as an arrow at the tip (1 mm per N)
    ax.annotate("", xy=(tip_mm[0] + wrench[0], tip_mm[1] + wrench[1]), xytext=tuple(tip_mm),
                arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 2})
    ax.set_title(
        f"depth {info.get('depth_mm', 0.0):.2f} mm   w {math.degrees(w):+.2f}°   "
        f"f = ({wrench[0]:+.1f} N, {wrench[1]:+.1f} N, {wrench[2]:+.2f} N·m)",
        fontsize=9,
    )

    # zoom on the mouth at the side of the peg's lowest corner
    lowest = outline[np.argmin(outline[:, 1])]
    side = 1.0 if lowest[0] > offset else -1.0
    wall_x = offset + side * D / 2
    half_window = 0.6
    zoom.set_xlim(wall_x - half_window, wall_x + half_window)
    centre_y = min(max(lowest[1], -H + half_window), half_window)
    zoom.set_ylim(centre_y - half_window, centre_y + half_window)
    zoom.axvspan(wall_x - side * (D - task.peg_width_mm) / 2, wall_x, color="gold", alpha=0.4,
                 label=f"clearance (D − d)/2 = {(D - task.peg_width_mm) / 2 * 1e3:.0f} µm")
    zoom.legend(loc="upper right", fontsize=7)
    zoom.set_title(f"mouth, {'right' if side > 0 else 'left'} wall (×{30 / half_window:.0f})", fontsize=9)
    for axis in (ax, zoom):
        axis.tick_params(labelsize=7)
        axis.set_xlabel("x [mm]", fontsize=8)
    ax.set_ylabel("y [mm]", fontsize=8)
    fig.tight_layout()
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image
