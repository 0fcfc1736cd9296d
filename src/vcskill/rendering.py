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


# --- the 3D cells (issue 21) ---------------------------------------------------------------------------
def peg_points3d(task: TaskConfig, height_mm: float = 8.0, n: int = 40) -> np.ndarray:
    """Points (N, 3) [mm] on the lower ``height_mm`` of the 3D peg's surface in its own frame (tip at the
    origin, axis +y): the sides, the 0.5 mm fillet and the bottom face, square or round (task.shape)."""
    R, r = task.peg_width_mm / 2, task.fillet_mm
    ys = np.linspace(r, height_mm, n // 2)
    arc = np.linspace(0.0, 0.5 * math.pi, 9)  # the fillet's quarter circle, from the side to the bottom
    if task.shape == "round":
        phi = np.linspace(0.0, 2 * math.pi, 4 * n, endpoint=False)
        radius = np.concatenate([np.full(len(ys), R), R - r + r * np.cos(arc), np.linspace(0.0, R - r, 6)])
        height = np.concatenate([ys, r - r * np.sin(arc), np.zeros(6)])
        return np.array([[q * math.cos(p), h, q * math.sin(p)]
                         for p in phi for q, h in zip(radius, height, strict=True)])
    a = R - r
    t = np.linspace(-a, a, n)
    points = []
    for sx, sz in ((1, 0), (-1, 0), (0, 1), (0, -1)):  # the four faces and their filleted bottom edges
        for u in t:
            for h in ys:
                points.append([R * sx + u * abs(sz), h, R * sz + u * abs(sx)])
            for c in arc:
                lateral = a + r * math.cos(c)
                points.append([lateral * sx + u * abs(sz), r - r * math.sin(c), lateral * sz + u * abs(sx)])
    for u in t[::4]:
        for v in t[::4]:
            points.append([u, 0.0, v])
    return np.array(points)


def draw_frame3d(task: TaskConfig, robot, info: dict, size_px: tuple[int, int] = (960, 480)) -> np.ndarray:
    """RGB image (H, W, 3) uint8 of a 3D cell: a 3D view of the peg over the hole's mouth, and a magnified
    section of the mouth in the vertical plane through the hole's axis toward the peg's lowest point."""
    from vcskill.sim.robot3d import rotation_matrix

    R = rotation_matrix(robot.pose[3:])
    tip = robot.tip_position * 1e3
    offset = np.array([robot.hole_offset[0], 0.0, robot.hole_offset[1]]) * 1e3
    D, H = task.hole_width_mm, task.hole_depth_mm
    points = peg_points3d(task) @ R.T + tip
    wrench = np.asarray(info.get("wrench", np.zeros(6)), dtype=float)

    fig = plt.figure(figsize=(size_px[0] / 100, size_px[1] / 100), dpi=100)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    zoom = fig.add_subplot(1, 2, 2)
    # the hole's outline at the mouth and at the floor (MuJoCo y up, drawn as the plot's vertical axis)
    if task.shape == "round":
        phi = np.linspace(0.0, 2 * math.pi, 65)
        ring = np.stack([D / 2 * np.cos(phi), np.zeros_like(phi), D / 2 * np.sin(phi)], axis=1)
    else:
        ring = D / 2 * np.array([[1, 0, 1], [-1, 0, 1], [-1, 0, -1], [1, 0, -1], [1, 0, 1]], dtype=float)
    for depth in (0.0, -10.0):  # the mouth and the walls 10 mm down (the view's depth)
        outline = ring + offset + [0.0, depth, 0.0]
        ax.plot(outline[:, 0], outline[:, 2], outline[:, 1], color="0.4", lw=1)
    ax.scatter(points[::3, 0], points[::3, 2], points[::3, 1], s=1, color="tab:blue", alpha=0.5)
    axis_end = tip + R[:, 1] * 20.0
    ax.plot([tip[0], axis_end[0]], [tip[2], axis_end[2]], [tip[1], axis_end[1]], color="navy", lw=1.5)
    span = 0.75 * D
    ax.set_xlim(offset[0] - span, offset[0] + span)
    ax.set_ylim(offset[2] - span, offset[2] + span)
    ax.set_zlim(-12.0, 12.0)
    ax.set_xlabel("x [mm]", fontsize=7)
    ax.set_ylabel("z [mm]", fontsize=7)
    ax.set_zlabel("y [mm]", fontsize=7)
    ax.tick_params(labelsize=6)
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, R[1, 1]))))
    ax.set_title(f"{task.shape} peg, depth {info.get('depth_mm', 0.0):.2f} mm, tilt {tilt:.2f}°\n"
                 f"f = ({', '.join(f'{v:+.1f}' for v in wrench[:3])}) N, "
                 f"m = ({', '.join(f'{v:+.2f}' for v in wrench[3:])}) N·m", fontsize=8)

    # the mouth, magnified: the section through the hole's axis toward the peg's lowest point
    lowest = points[np.argmin(points[:, 1])]
    u = lowest - offset
    u = np.array([u[0], 0.0, u[2]])
    u = u / np.linalg.norm(u) if np.linalg.norm(u) > 1e-9 else np.array([1.0, 0.0, 0.0])
    normal = np.cross(u, [0.0, 1.0, 0.0])
    rel = points - offset
    section = rel[np.abs(rel @ normal) < 0.15]  # the peg's surface points near the section plane
    # the wall along u: the square hole's wall is D/2 away along its normal, so D/2 / max(|u_x|, |u_z|) along u
    wall = D / 2 if task.shape == "round" else D / 2 / max(abs(u[0]), abs(u[2]))
    half_window = 0.6
    centre_y = min(max(float(lowest[1]), -H + half_window), half_window)
    zoom.add_patch(Rectangle((wall, -H), 2.0, H, color="0.55"))
    zoom.scatter(section @ u, section[:, 1], s=2, color="tab:blue")
    zoom.axvspan(wall - (D - task.peg_width_mm) / 2, wall, color="gold", alpha=0.4,
                 label=f"clearance (D − d)/2 = {(D - task.peg_width_mm) / 2 * 1e3:.0f} µm")
    zoom.set_xlim(wall - half_window, wall + half_window)
    zoom.set_ylim(centre_y - half_window, centre_y + half_window)
    zoom.set_aspect("equal")
    zoom.legend(loc="upper right", fontsize=7)
    zoom.set_title(f"mouth toward the lowest point, {math.degrees(math.atan2(u[2], u[0])):+.0f}° from +x "
                   f"(×{30 / half_window:.0f})", fontsize=9)
    zoom.set_xlabel("along the section [mm] from the hole's axis", fontsize=8)
    zoom.set_ylabel("y [mm]", fontsize=8)
    zoom.tick_params(labelsize=7)
    fig.tight_layout()
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image
