"""The wire format of ``navwm serve``: JSON requests in, plain numbers out, every bad field named.

A request is JSON. Images travel base64-encoded (JPEG or PNG bytes, any size: resized to the
model's frames as the command line resizes them). Depth is optional and travels either as
``{"png16_mm": base64 PNG}`` (16-bit, millimetres, as RGB-D cameras give it) or exactly as
``{"f32": base64 little-endian float32 bytes, "shape": [H, W]}`` (metres). Poses are ``[x, y, yaw]``
in the robot's odometry frame (start pose = origin, x forward, y left), metres and radians.

Every parse error is a :class:`RequestError` naming the field (``observation.image``,
``goal.point``...) and what was wrong; the server answers it with a 4xx, never a 500.
"""

from __future__ import annotations

import base64
import binascii
import io
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from navwm_cli.data.format import resize_depth
from navwm_cli.errors import NavwmError

GOAL_KINDS = ("image", "text", "point")
#: The largest decoded image side accepted (a 4K frame), against decompression bombs.
MAX_IMAGE_SIDE = 4096


class RequestError(NavwmError):
    """A request field is missing or malformed: ``status`` 4xx, ``field`` its dotted name."""

    def __init__(self, field: str, message: str, status: int = 422) -> None:
        super().__init__(f"{field}: {message}")
        self.field, self.message, self.status = field, message, status

    def to_dict(self) -> dict[str, Any]:
        return {"error": {"field": self.field, "message": self.message}}


def _get(body: dict[str, Any], key: str, field: str, kind: type | tuple[type, ...], required: bool = True) -> Any:
    if not isinstance(body, dict):
        raise RequestError(field.rpartition(".")[0] or field, "must be a JSON object")
    if key not in body or body[key] is None:
        if required:
            raise RequestError(field, "missing")
        return None
    value = body[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):  # JSON true is not a number
        names = " or ".join(k.__name__ for k in kinds)
        raise RequestError(field, f"must be {names}, got {type(value).__name__}")
    return value


def _b64(text: str, field: str) -> bytes:
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise RequestError(field, "is not valid base64") from None


def decode_image(text: Any, size: int, field: str) -> np.ndarray:
    """base64 JPEG/PNG -> (size, size, 3) uint8, resized as ``data.format.load_image`` resizes."""
    if not isinstance(text, str):
        raise RequestError(field, f"must be a base64 string of JPEG or PNG bytes, got {type(text).__name__}")
    raw = _b64(text, field)
    try:
        with Image.open(io.BytesIO(raw)) as im:
            if im.format not in ("JPEG", "PNG"):
                raise RequestError(field, f"must be JPEG or PNG, got {im.format}")
            if max(im.size) > MAX_IMAGE_SIDE:
                raise RequestError(field, f"is {im.size[0]}x{im.size[1]} px; at most {MAX_IMAGE_SIDE} px a side")
            im = im.convert("RGB")
            if im.size != (size, size):
                im = im.resize((size, size), Image.BICUBIC)
            return np.asarray(im)
    except (UnidentifiedImageError, OSError, Image.DecompressionBombError, SyntaxError, ValueError):
        raise RequestError(field, "cannot be decoded as JPEG or PNG") from None


def encode_image(rgb: np.ndarray, fmt: str = "PNG", quality: int = 90) -> str:
    """(H, W, 3) uint8 -> base64 PNG (lossless) or JPEG."""
    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(buf, format=fmt, **({"quality": quality} if fmt == "JPEG" else {}))
    return base64.b64encode(buf.getvalue()).decode("ascii")


def decode_depth(body: Any, size: int, field: str) -> np.ndarray:
    """``{"f32": ..., "shape": [H, W]}`` or ``{"png16_mm": ...}`` -> (size, size) float32 metres."""
    if not isinstance(body, dict):
        raise RequestError(field, 'must be {"f32": base64, "shape": [H, W]} or {"png16_mm": base64}')
    if "f32" in body:
        shape = body.get("shape")
        if (not isinstance(shape, list) or len(shape) != 2 or not all(isinstance(v, int) and 0 < v <= MAX_IMAGE_SIDE
                                                                      for v in shape)):
            raise RequestError(f"{field}.shape", f"must be [H, W], two positive integers up to {MAX_IMAGE_SIDE}")
        raw = _b64(body["f32"], f"{field}.f32") if isinstance(body["f32"], str) else None
        if raw is None or len(raw) != 4 * shape[0] * shape[1]:
            raise RequestError(f"{field}.f32", f"must be base64 of {shape[0]}x{shape[1]} little-endian float32 "
                               f"({4 * shape[0] * shape[1]} bytes)")
        depth = np.frombuffer(raw, dtype="<f4").reshape(shape).astype(np.float32)
    elif "png16_mm" in body:
        raw = _b64(body["png16_mm"], f"{field}.png16_mm") if isinstance(body["png16_mm"], str) else b""
        try:
            with Image.open(io.BytesIO(raw)) as im:
                if im.format != "PNG" or im.mode not in ("I;16", "I;16B", "I"):
                    raise RequestError(f"{field}.png16_mm", f"must be a 16-bit PNG, got {im.format} {im.mode}")
                depth = np.asarray(im, dtype=np.float32) / 1000.0
        except (UnidentifiedImageError, OSError, SyntaxError, ValueError):
            raise RequestError(f"{field}.png16_mm", "cannot be decoded as a 16-bit PNG") from None
    else:
        raise RequestError(field, 'must hold "f32" (with "shape") or "png16_mm"')
    if not np.all(np.isfinite(depth)) or depth.min() < 0:
        raise RequestError(field, "must be finite and non-negative metres")
    return resize_depth(depth, size)


def encode_depth(depth: np.ndarray) -> dict[str, Any]:
    """(H, W) metres -> the exact ``f32`` form."""
    d = np.ascontiguousarray(depth, dtype="<f4")
    return {"f32": base64.b64encode(d.tobytes()).decode("ascii"), "shape": list(d.shape)}


def decode_numbers(value: Any, count: int, field: str) -> np.ndarray:
    """A list of ``count`` finite numbers."""
    if (not isinstance(value, list) or len(value) != count
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
        raise RequestError(field, f"must be a list of {count} numbers")
    out = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise RequestError(field, "must be finite (no NaN or infinity)")
    return out


@dataclass
class Goal:
    kind: str  # image | text | point
    value: Any  # (H, W, 3) uint8, a sentence, or (2,) odometry-frame metres


def decode_goal(body: Any, size: int, field: str = "goal") -> Goal:
    if body is None:
        raise RequestError(field, "missing")
    kind = _get(body, "kind", f"{field}.kind", str)
    if kind not in GOAL_KINDS:
        raise RequestError(f"{field}.kind", f"must be one of {', '.join(GOAL_KINDS)}, got {kind!r}")
    if kind == "image":
        return Goal(kind, decode_image(_get(body, "image", f"{field}.image", str), size, f"{field}.image"))
    if kind == "text":
        text = _get(body, "text", f"{field}.text", str)
        if not text.strip() or len(text) > 1000:
            raise RequestError(f"{field}.text", "must be a non-empty sentence of at most 1000 characters")
        return Goal(kind, text)
    return Goal(kind, decode_numbers(_get(body, "point", f"{field}.point", list), 2, f"{field}.point"))


@dataclass
class Observation:
    rgb: np.ndarray  # (H, W, 3) uint8 at the model's size
    depth: np.ndarray | None  # (H, W) metres
    pose: np.ndarray  # (3,) odometry


def decode_observation(body: Any, size: int, field: str = "observation", pose_required: bool = False) -> Observation:
    if body is None:
        raise RequestError(field, "missing")
    image = _get(body, "image", f"{field}.image", str)
    depth = body.get("depth") if isinstance(body, dict) else None
    pose = body.get("pose") if isinstance(body, dict) else None
    if pose is None and pose_required:
        raise RequestError(f"{field}.pose", "missing (the robot's odometry pose [x, y, yaw])")
    return Observation(rgb=decode_image(image, size, f"{field}.image"),
                       depth=None if depth is None else decode_depth(depth, size, f"{field}.depth"),
                       pose=np.zeros(3) if pose is None else decode_numbers(pose, 3, f"{field}.pose"))


def decode_int(body: dict[str, Any], key: str, default: int, low: int, high: int, field: str | None = None) -> int:
    field = field or key
    value = _get(body, key, field, int, required=False)
    if value is None:
        return default
    if not low <= value <= high:
        raise RequestError(field, f"must be an integer in [{low}, {high}], got {value}")
    return int(value)


def plan_reply(plan: Any, seconds: dict[str, float]) -> dict[str, Any]:
    """A plan as JSON: the first command, the whole command sequence, waypoints, cost, timing."""
    velocities = np.asarray(plan.velocities, dtype=np.float64)
    return {"command": velocities[0].tolist() if len(velocities) else [0.0, 0.0],
            "stop": len(velocities) == 0,
            "commands": velocities.tolist(), "waypoints": np.asarray(plan.waypoints, dtype=np.float64).tolist(),
            "cost": float(plan.cost) if math.isfinite(float(plan.cost)) else None,
            "timing": {"plan_s": float(plan.seconds), "model_s": float(plan.model_seconds), **seconds}}
