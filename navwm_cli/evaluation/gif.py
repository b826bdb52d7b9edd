"""Episode GIFs a person can read: three labelled panels, real | imagined | goal, and a caption.

:func:`gif_frame` composes one frame of a plan step: the robot's real view, the last imagined
frame of the plan it chose and the goal, each upscaled ``scale`` times (nearest neighbour, so
the pixels the model saw stay visible), a label over each panel and a caption line under them
with the step and the plan's cost, in PIL's default font. A goal that is not an image (a
sentence, a point) is written into its panel instead (:func:`goal_for_gif` picks what an
episode's goal shows). The frames of an episode are all one size, so they make one GIF.
"""

from __future__ import annotations

import textwrap
from typing import Any

import numpy as np

SCALE = 4  # nearest-neighbour upscaling of each panel
LABELS = ("real", "imagined", "goal")
PAD = 4  # pixels between panels and around the text lines
BACKGROUND = (24, 24, 24)
TEXT = (235, 235, 235)


def _font() -> Any:
    from PIL import ImageFont

    return ImageFont.load_default()


def _line_height(font: Any) -> int:
    from PIL import Image, ImageDraw

    box = ImageDraw.Draw(Image.new("RGB", (1, 1))).textbbox((0, 0), "Ag", font=font)
    return int(box[3] - box[1])


def _as_image(frame: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(frame)
    if a.ndim != 3 or a.shape[-1] != 3 or a.dtype != np.uint8:
        raise ValueError(f"the {what} frame must be (H, W, 3) uint8, got {a.shape} {a.dtype}")
    return a


def _upscale(frame: np.ndarray, scale: int) -> np.ndarray:
    return frame.repeat(scale, axis=0).repeat(scale, axis=1)  # (H s, W s, 3), nearest neighbour


def _text_panel(text: str, height: int, width: int, font: Any) -> np.ndarray:
    """(height, width, 3) uint8: ``text`` wrapped to the panel's width on the background colour."""
    from PIL import Image, ImageDraw

    image = Image.new("RGB", (width, height), BACKGROUND)
    draw = ImageDraw.Draw(image)
    chars = max(8, int(width / max(1.0, draw.textlength("x", font=font))) - 1)
    y = PAD
    for line in textwrap.wrap(text, chars) or [""]:
        draw.text((PAD, y), line, fill=TEXT, font=font)
        y += _line_height(font) + PAD
    return np.asarray(image)


def _goal_panel(goal: np.ndarray | str, height: int, width: int, scale: int, font: Any) -> np.ndarray:
    if isinstance(goal, str):
        return _text_panel(goal, height, width, font)
    image = _upscale(_as_image(goal, "goal"), scale)
    if image.shape[:2] == (height, width):
        return image
    from PIL import Image  # a goal rendered at another size: fitted to the panel, still nearest

    return np.asarray(Image.fromarray(image).resize((width, height), Image.NEAREST))


def gif_frame(real: np.ndarray, imagined: np.ndarray, goal: np.ndarray | str, *, step: int, cost: float,
              scale: int = SCALE) -> np.ndarray:
    """One GIF frame: real | imagined | goal panels, labelled, over a ``step N   cost C`` caption.

    ``real`` and ``imagined`` are (H, W, 3) uint8 (the robot's view, the chosen plan's last
    imagined frame); ``goal`` is a goal image (any size; fitted to the panel) or the text that
    stands for it. Returns (label + H * scale + caption, 3 * W * scale + padding, 3) uint8.
    """
    if scale < 1:
        raise ValueError(f"scale must be at least 1, got {scale}")
    real, imagined = _as_image(real, "real"), _as_image(imagined, "imagined")
    if real.shape != imagined.shape:
        raise ValueError(f"the real frame {real.shape} and the imagined frame {imagined.shape} differ in size")
    from PIL import Image, ImageDraw

    font = _font()
    h, w = real.shape[0] * scale, real.shape[1] * scale
    line = _line_height(font) + 2 * PAD
    panels = [_upscale(real, scale), _upscale(imagined, scale), _goal_panel(goal, h, w, scale, font)]
    canvas = Image.new("RGB", (3 * w + 4 * PAD, line + h + line), BACKGROUND)
    draw = ImageDraw.Draw(canvas)
    for k, (label, panel) in enumerate(zip(LABELS, panels, strict=True)):
        x = PAD + k * (w + PAD)
        canvas.paste(Image.fromarray(panel), (x, line))
        draw.text((x, PAD), label, fill=TEXT, font=font)
    draw.text((PAD, line + h + PAD), f"step {step}   cost {cost:.4g}", fill=TEXT, font=font)
    return np.asarray(canvas)


def goal_for_gif(episode: Any, env: Any) -> np.ndarray | str:
    """What an episode's goal panel shows: the goal view (image), the sentence (language) or the point."""
    if episode.task == "image":
        return env.render_at(episode.goal_pose).rgb
    if episode.task == "language":
        return episode.instruction
    x, y = episode.goal_point[:2]
    return f"point goal: {x:.2f} m ahead, {y:.2f} m left of the start"


__all__ = ["LABELS", "SCALE", "gif_frame", "goal_for_gif"]
