"""Pictures of an episode: a top-down rgb_array frame (Pillow) and a PNG of a whole run (matplotlib)."""

from __future__ import annotations

import math

import numpy as np

from vvenv.files import save_figure
from vvenv.scenarios.courses import Course
from vvenv.simulator.vehicles import VehicleParams


def _body_polygon(vehicle: VehicleParams, x: float, y: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = 0.5 * vehicle.body_length, 0.5 * vehicle.body_width
    return np.array([(x + c * a - s * b, y + s * a + c * b) for a, b in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))])


def top_down(
    course: Course, vehicle: VehicleParams, truth, trace, size: tuple[int, int] = (640, 400), span: float = 80.0
) -> np.ndarray:
    """An (H, W, 3) uint8 image centred on the car: road band, path, cones, the driven trace, the car.

    ``span`` is the width of the view [m].
    """
    from PIL import Image, ImageDraw

    width, height = size
    scale = width / span
    cx, cy = truth.position[0], truth.position[1]

    def px(points):
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        return [(width / 2 + (p[0] - cx) * scale, height / 2 - (p[1] - cy) * scale) for p in pts]

    image = Image.new("RGB", size, (92, 130, 80))
    draw = ImageDraw.Draw(image)
    path = course.path
    near = (np.abs(path.x - cx) < span) & (np.abs(path.y - cy) < span)
    pts = np.stack([path.x[near], path.y[near]], axis=1)
    if len(pts) > 1:
        road = min(course.half_width, 6.0)
        draw.line(px(pts), fill=(70, 70, 75), width=max(1, int(2 * road * scale)))
        draw.line(px(pts), fill=(230, 230, 120), width=1)
    for cone in course.cones:
        (u, v), r = px(cone)[0], max(2.0, 0.2 * scale)
        draw.ellipse((u - r, v - r, u + r, v + r), fill=(255, 120, 0))
    trace = np.asarray(trace, dtype=float)
    if len(trace) > 1:
        draw.line(px(trace[-2000:]), fill=(40, 120, 255), width=2)
    draw.polygon(px(_body_polygon(vehicle, cx, cy, truth.yaw)), fill=(200, 30, 30), outline=(255, 255, 255))
    return np.asarray(image, dtype=np.uint8)


def save_episode_png(filename, course: Course, vehicle: VehicleParams, trace, title: str = "", yaws=None) -> None:
    """A PNG of a run: the reference path, cones and gates, the driven CG trace and car outlines [m]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trace = np.asarray(trace, dtype=float)
    fig, ax = plt.subplots(figsize=(10, 4.5), dpi=110)
    ax.plot(course.path.x, course.path.y, "--", color="0.5", lw=1, label="reference path")
    for gate in course.gates:
        for y in (gate.y_right, gate.y_left):
            ax.plot([gate.x0, gate.x1], [y, y], color="tab:orange", lw=1)
    if len(course.cones):
        ax.plot(course.cones[:, 0], course.cones[:, 1], "^", color="tab:orange", ms=5, label="cones")
    ax.plot(trace[:, 0], trace[:, 1], color="tab:blue", lw=1.5, label="driven (CG)")
    if yaws is not None:
        for k in range(0, len(trace), max(1, len(trace) // 12)):
            poly = _body_polygon(vehicle, trace[k, 0], trace[k, 1], yaws[k])
            ax.fill(poly[:, 0], poly[:, 1], fc="none", ec="tab:red", lw=0.7)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    save_figure(fig, filename)
    plt.close(fig)
