"""Top-down floor-plan pictures of an apartment with trajectories, poses and goals."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from navwm_cli.sim.scene import ApartmentSpec

#: Colours handed to trajectories that come without one.
TRAJECTORY_COLOURS = [(230, 25, 75), (0, 130, 200), (60, 180, 75), (245, 130, 48),
                      (145, 30, 180), (70, 240, 240), (240, 50, 230), (128, 128, 0)]

_CLASS_ABBREVIATIONS = {"tv stand": "tv", "wardrobe": "wdrb", "armchair": "arm", "cabinet": "cab"}


def _rgb255(rgb: Sequence[float]) -> tuple[int, int, int]:
    """A 0-1 colour as 0-255 integers."""
    return tuple(int(round(255 * min(max(c, 0.0), 1.0))) for c in rgb)  # type: ignore[return-value]


def render_topdown(
    spec: ApartmentSpec,
    trajectories: Sequence[Any] = (),
    poses: Sequence[Any] = (),
    goals: Sequence[Any] = (),
    px_per_m: float = 40,
    labels: bool = True,
    colours: Sequence[tuple[int, int, int]] | None = None,
    margin_m: float = 0.3,
) -> np.ndarray:
    """The apartment seen from above as an (H, W, 3) uint8 image, +y pointing up.

    ``trajectories`` are (K, 2) or (K, 3) arrays drawn as polylines (``colours`` gives one
    0-255 colour each); ``poses`` are (x, y, yaw) drawn as arrows; ``goals`` are xy (or
    poses) drawn as crosses.
    """
    x0, y0, x1, y1 = spec.bounds
    width = int(math.ceil((x1 - x0 + 2 * margin_m) * px_per_m))
    height = int(math.ceil((y1 - y0 + 2 * margin_m) * px_per_m))

    def px(x: float, y: float) -> tuple[float, float]:
        return (x - x0 + margin_m) * px_per_m, (y1 - y + margin_m) * px_per_m

    def rect(cx: float, cy: float, hx: float, hy: float) -> list[tuple[float, float]]:
        return [px(cx - hx, cy + hy), px(cx + hx, cy - hy)]

    image = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    for room in spec.rooms:
        rx0, ry0, rx1, ry1 = room.rect
        draw.rectangle([px(rx0, ry1), px(rx1, ry0)], fill=_rgb255(room.floor_rgb))
    for wall in spec.walls:
        draw.rectangle(rect(*wall.center, *wall.half_size), fill=(0, 0, 0))
    for obj in spec.objects:
        fill = _rgb255(obj.rgb)
        draw.rectangle(rect(*obj.center, *obj.half_xy), fill=fill, outline=(40, 40, 40))
        # A tick on the front edge shows which way the object faces.
        fx = obj.center[0] + math.cos(obj.yaw) * obj.half_size[0]
        fy = obj.center[1] + math.sin(obj.yaw) * obj.half_size[0]
        draw.line([px(*obj.center), px(fx, fy)], fill=(40, 40, 40), width=1)
    if labels:
        for room in spec.rooms:
            rx0, _, _, ry1 = room.rect
            draw.text(px(rx0 + 0.15, ry1 - 0.15), room.name, fill=(20, 20, 20))
        for obj in spec.objects:
            short = f"{obj.colour} {_CLASS_ABBREVIATIONS.get(obj.cls, obj.cls)}"
            x, y = px(*obj.center)
            left = min(max(x - 3 * len(short), 1), width - 6 * len(short) - 1)
            draw.text((left, y - 5), short, fill=(0, 0, 0), stroke_width=1,
                      stroke_fill=(255, 255, 255))
    palette = list(colours) if colours is not None else TRAJECTORY_COLOURS
    for k, trajectory in enumerate(trajectories):
        points = np.asarray(trajectory, dtype=float).reshape(-1, np.shape(trajectory)[-1])[:, :2]
        colour = tuple(palette[k % len(palette)])
        if len(points) >= 2:
            draw.line([px(*p) for p in points], fill=colour, width=max(2, int(px_per_m / 15)))
        if len(points) >= 1:
            sx, sy = px(*points[0])
            draw.ellipse([sx - 3, sy - 3, sx + 3, sy + 3], fill=colour)
    arrow = 0.35 * px_per_m
    for pose in poses:
        x, y, yaw = (float(v) for v in np.asarray(pose, dtype=float)[:3])
        cx, cy = px(x, y)
        tip = (cx + arrow * math.cos(yaw), cy - arrow * math.sin(yaw))
        left = (cx + 0.4 * arrow * math.cos(yaw + 2.4), cy - 0.4 * arrow * math.sin(yaw + 2.4))
        right = (cx + 0.4 * arrow * math.cos(yaw - 2.4), cy - 0.4 * arrow * math.sin(yaw - 2.4))
        draw.polygon([tip, left, right], fill=(20, 20, 200), outline=(255, 255, 255))
    size = 0.18 * px_per_m
    for goal in goals:
        gx, gy = px(*np.asarray(goal, dtype=float)[:2])
        draw.line([(gx - size, gy - size), (gx + size, gy + size)], fill=(220, 0, 0), width=3)
        draw.line([(gx - size, gy + size), (gx + size, gy - size)], fill=(220, 0, 0), width=3)
    return np.asarray(image, dtype=np.uint8)
