"""The wire format of ``navwm serve``: JSON requests in, plain numbers out, every bad field named.

A request is JSON. Images travel base64-encoded (JPEG or PNG bytes, any size: resized to the
model's frames as the command line resizes them). Depth is optional and travels either as
``{"png16_mm": base64 PNG}`` (16-bit, millimetres, as RGB-D cameras give it) or exactly as
``{"f32": base64 little-endian float32 bytes, "shape": [H, W]}`` (metres). Poses are ``[x, y, yaw]``
in the robot's odometry frame (start pose = origin, x forward, y left), metres and radians.

Every parse error is a :class:`RequestError` naming the field (``observation.image``,
``goal.point``...) and what was wrong; the server answers it with a 4xx, never a 500. Before
anything is decoded, a message is held to limits that bound the work it can cause: JSON nested at
most :data:`MAX_JSON_DEPTH` deep with numbers of at most :data:`MAX_NUMBER_CHARS` characters
(:func:`parse_json`), every image and depth map at most :data:`MAX_IMAGE_SIDE` a side as its
header declares it, and all of one message's images together at most a :class:`PixelBudget`
(a route of at most ``max_route`` frames).
"""

from __future__ import annotations

import base64
import binascii
import io
import json
import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from navwm_cli.data.format import fit_image, resize_depth
from navwm_cli.errors import NavwmError

GOAL_KINDS = ("image", "text", "point")
#: The largest decoded image side accepted (a 4K frame), against decompression bombs.
MAX_IMAGE_SIDE = 4096
#: The deepest JSON nesting accepted (a request needs 4 levels; Python's parser recurses).
MAX_JSON_DEPTH = 32
#: The longest JSON number accepted, in characters (Python refuses ints of over 4300 digits itself).
MAX_NUMBER_CHARS = 64
#: The most items (array elements and object members) one JSON message may hold: a request needs
#: tens, a route one per frame. It bounds the objects a parse creates, and so the time the parser
#: holds the interpreter: 4 MiB of ``[],`` was 0.56 s in one call, 65536 items are about 25 ms.
MAX_JSON_ITEMS = 1 << 16
#: The longest error message sent back (a message may quote a client's text).
MAX_ERROR_CHARS = 240
#: The pixels one message may declare over all its images together (e.g. a route), by default:
#: four 4K frames, about a second of PNG decoding on one core.
MAX_MESSAGE_PIXELS = 4 * MAX_IMAGE_SIDE**2
#: The most frames a topological route may have, by default.
MAX_ROUTE_FRAMES = 512
#: The fields of each object a request holds; any other field is refused (422), naming it.
PLAN_FIELDS = ("observation", "goal", "seed", "warm_start", "world_pose")  # POST /v1/plan
SESSION_START_FIELDS = ("goal", "seed", "route")  # a session's first message (or a new goal)
SESSION_STEP_FIELDS = ("observation", "world_pose")  # every other message of a session
OBSERVATION_FIELDS = ("image", "depth", "pose")
DEPTH_FIELDS = {"f32": ("f32", "shape"), "png16_mm": ("png16_mm",)}


class RequestError(NavwmError):
    """A request field is missing or malformed: ``status`` 4xx (or 503), ``field`` its dotted name;
    ``retry_after`` seconds where trying again later may succeed (429, 503)."""

    def __init__(self, field: str, message: str, status: int = 422, retry_after: int | None = None) -> None:
        message = message if len(message) <= MAX_ERROR_CHARS else message[:MAX_ERROR_CHARS] + "…"
        # Client text may carry lone surrogates (JSON escapes can, UTF-8 cannot): written as escapes.
        field, message = (t.encode("utf-8", "backslashreplace").decode("utf-8") for t in (field, message))
        super().__init__(f"{field}: {message}")
        self.field, self.message, self.status, self.retry_after = field, message, status, retry_after

    def to_dict(self) -> dict[str, Any]:
        return {"error": {"field": self.field, "message": self.message}}

    def reply(self) -> dict[str, Any]:
        """The WebSocket form: the error, its status, and ``retry_after_s`` where it applies."""
        out: dict[str, Any] = {**self.to_dict(), "status": self.status}
        if self.retry_after is not None:
            out["retry_after_s"] = self.retry_after
        return out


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


# The scanner's byte classes: the steps of nesting, the characters of a JSON number, its first characters.
_NESTING = np.zeros(256, np.int8)
_NESTING[[ord("["), ord("{")]], _NESTING[[ord("]"), ord("}")]] = 1, -1
_NUMBER = np.zeros(256, bool)
_NUMBER[list(b"0123456789+-.eE")] = True
_NUMBER_START = np.zeros(256, bool)
_NUMBER_START[list(b"0123456789-")] = True  # (the e of true and false is no number)


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The runs of True in a boolean array: (starts, ends), ends exclusive."""
    edges = np.diff(mask.view(np.int8), prepend=np.int8(0), append=np.int8(0))  # (n + 1,)
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


@dataclass(frozen=True)
class JsonShape:
    """What :func:`scan_json` measures of a JSON text, outside its strings."""

    depth: int  # the deepest nesting of arrays and objects
    longest_number: int  # characters of the longest number
    items: int  # array elements and object members (commas + 1): about the objects a parse creates
    balanced: bool  # every string closed and every bracket closed (else it cannot be JSON)


def scan_json(data: bytes) -> JsonShape:
    """One linear pass over JSON bytes, before any parsing: nesting depth, longest number, items.

    Vectorised over the bytes (no regex, no Python loop, a fixed number of array operations): a
    quote ends a string unless an odd run of backslashes stands right before it, and a byte lies
    outside every string when an even number of string quotes precede it. Exact for valid JSON;
    on text that is not JSON the parser refuses whatever the scan lets through.
    """
    b = np.frombuffer(data, dtype=np.uint8)  # (n,)
    index = np.int32 if len(b) < 2**31 else np.int64
    quote = b == ord('"')  # (n,)
    backslash = b == ord("\\")
    if backslash.any():
        at = np.arange(len(b), dtype=index)
        last_other = np.maximum.accumulate(np.where(backslash, -1, at))  # the last non-backslash at or before
        escapes_next = backslash & (((at - last_other) & 1) == 1)  # an odd run of backslashes ends here
        quote[1:] &= ~escapes_next[:-1]
    opened = np.cumsum(quote, dtype=index)  # string quotes so far (an opening quote counts itself)
    outside = ((opened & 1) == 0) & ~quote  # (n,) bytes outside every string
    depths = np.cumsum(_NESTING[b] * outside, dtype=index)
    starts, ends = _runs(_NUMBER[b] & outside)
    numbers = _NUMBER_START[b[starts]]
    return JsonShape(depth=int(depths.max(initial=0)), longest_number=int((ends - starts)[numbers].max(initial=0)),
                     items=int(np.count_nonzero((b == ord(",")) & outside)) + 1,
                     balanced=not len(b) or (int(opened[-1]) % 2 == 0 and int(depths[-1]) == 0))


def parse_json(raw: bytes | str, field: str = "body") -> Any:
    """JSON text -> Python in linear time, refusing (400) nesting deeper than :data:`MAX_JSON_DEPTH`,
    numbers longer than :data:`MAX_NUMBER_CHARS` and more than :data:`MAX_JSON_ITEMS` items (all
    measured by :func:`scan_json` before parsing, so the parse is bounded), and (422) an object
    that repeats a key, naming where."""
    data = raw.encode("utf-8", "surrogatepass") if isinstance(raw, str) else bytes(raw)
    shape = scan_json(data)
    if not shape.balanced:
        raise RequestError(field, "is not JSON (a string or a bracket is never closed)", status=400)
    for measured, limit, what in ((shape.depth, MAX_JSON_DEPTH, "is nested {} deep"),
                                  (shape.longest_number, MAX_NUMBER_CHARS, "holds a number of {} characters"),
                                  (shape.items, MAX_JSON_ITEMS, "holds {} items")):
        if measured > limit:
            raise RequestError(field, f"{what.format(measured)}; at most {limit}", status=400)
    repeated: list[tuple[dict[str, Any], str]] = []

    def unique(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out = dict(pairs)
        if len(out) < len(pairs) and not repeated:  # the first repeated key of the first such object
            seen: set[str] = set()
            for key, _ in pairs:
                if key in seen:
                    repeated.append((out, key))
                    break
                seen.add(key)
        return out

    try:
        value = json.loads(data, object_pairs_hook=unique)
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
        raise RequestError(field, "is not JSON", status=400) from None
    if repeated:
        where, key = repeated[0]
        raise RequestError(_path_of(value, where, field), f"has the key {shown(key)} more than once; keys must be unique")
    return value


def _path_of(root: Any, target: Any, field: str) -> str:
    """The dotted name of ``target`` inside ``root`` (by identity), ``field`` naming the root."""
    stack = [(root, field)]
    while stack:
        node, name = stack.pop()
        if node is target:
            return name
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for key, child in items:
            if isinstance(child, dict | list):
                stack.append((child, f"{name}[{key}]" if isinstance(key, int) else child_field(name, clip(key))))
    return field


def clip(text: str, limit: int = 32) -> str:
    """Client text as an error may show it: at most ``limit`` characters, cut with an ellipsis."""
    return text if len(text) <= limit else text[:limit] + "…"


def shown(value: Any) -> str:
    """A client's value quoted in an error, cut short (:func:`clip`)."""
    return repr(clip(value)) if isinstance(value, str) else clip(repr(value))


def child_field(field: str, key: str) -> str:
    """The dotted name of ``key`` inside ``field`` (the request body itself has no name of its own);
    a key that is not a name is written ``field["key"]``."""
    if not key.isidentifier():
        return f"{field or 'body'}[{json.dumps(key)}]"
    return f"{field}.{key}" if field not in ("", "body", "message") else key


def check_fields(body: dict[str, Any], allowed: tuple[str, ...], field: str, what: str) -> None:
    """422 naming the first field of ``body`` that is not ``allowed`` (a misspelt option is never ignored)."""
    unknown = [k for k in body if k not in allowed]
    if unknown:
        others = f" (also unknown: {', '.join(clip(k) for k in unknown[1:4])}{', ...' if len(unknown) > 4 else ''})"
        raise RequestError(child_field(field, clip(unknown[0])),
                           f"is not a field of {what}; its fields are {', '.join(allowed)}"
                           + (others if len(unknown) > 1 else ""))


class PixelBudget:
    """The pixels one message's images may still declare (headers are read before any decoding)."""

    def __init__(self, pixels: int = MAX_MESSAGE_PIXELS) -> None:
        self.limit, self.left = int(pixels), int(pixels)

    def take(self, width: int, height: int, field: str) -> None:
        if max(width, height) > MAX_IMAGE_SIDE:
            raise RequestError(field, f"is {width}x{height} px; at most {MAX_IMAGE_SIDE} px a side")
        if width * height > self.left:
            raise RequestError(field, f"is {width}x{height} px, past the message's limit of {self.limit} pixels "
                               "over all its images")
        self.left -= width * height


def _open_image(raw: bytes, field: str, budget: PixelBudget | None, formats: tuple[str, ...]) -> Image.Image:
    """PIL image of ``raw`` (not yet decoded), its declared size checked against the limits."""
    try:
        with warnings.catch_warnings():  # sizes are checked below, against limits far under PIL's warning
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            im = Image.open(io.BytesIO(raw))
    except (UnidentifiedImageError, OSError, Image.DecompressionBombError, SyntaxError, ValueError):
        raise RequestError(field, f"cannot be decoded as {' or '.join(formats)}") from None
    if im.format not in formats:
        raise RequestError(field, f"must be {' or '.join(formats)}, got {im.format}")
    (budget or PixelBudget()).take(*im.size, field)
    return im


def _b64(text: str, field: str) -> bytes:
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise RequestError(field, "is not valid base64") from None


def decode_image(text: Any, size: Any, field: str, budget: PixelBudget | None = None) -> np.ndarray:
    """base64 JPEG/PNG -> (H, W, 3) uint8 for frames of ``size`` (an int, ``"HEIGHTxWIDTH"`` or (h, w)),
    centre-cropped to its aspect and resized as ``data.format.load_image`` does."""
    if not isinstance(text, str):
        raise RequestError(field, f"must be a base64 string of JPEG or PNG bytes, got {type(text).__name__}")
    raw = _b64(text, field)
    try:
        with _open_image(raw, field, budget, ("JPEG", "PNG")) as im:
            return np.asarray(fit_image(im.convert("RGB"), size))
    except (UnidentifiedImageError, OSError, Image.DecompressionBombError, SyntaxError, ValueError):
        raise RequestError(field, "cannot be decoded as JPEG or PNG") from None


def encode_image(rgb: np.ndarray, fmt: str = "PNG", quality: int = 90) -> str:
    """(H, W, 3) uint8 -> base64 PNG (lossless) or JPEG."""
    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(buf, format=fmt, **({"quality": quality} if fmt == "JPEG" else {}))
    return base64.b64encode(buf.getvalue()).decode("ascii")


def decode_route(value: Any, size: Any, budget: PixelBudget, max_frames: int = MAX_ROUTE_FRAMES,
                 field: str = "route") -> list[np.ndarray]:
    """A list of base64 images (a prior traversal, goal last) -> frames; at most ``max_frames``."""
    if value is None:
        return []
    if not isinstance(value, list):
        raise RequestError(field, "must be a list of base64 images")
    if len(value) > max_frames:
        raise RequestError(field, f"has {len(value)} frames; at most {max_frames}")
    return [decode_image(r, size, f"{field}[{i}]", budget) for i, r in enumerate(value)]


def decode_depth(body: Any, size: Any, field: str, budget: PixelBudget | None = None) -> np.ndarray:
    """``{"f32": ..., "shape": [H, W]}`` or ``{"png16_mm": ...}`` -> (H, W) float32 metres at the frames' ``size``."""
    if not isinstance(body, dict):
        raise RequestError(field, 'must be {"f32": base64, "shape": [H, W]} or {"png16_mm": base64}')
    form = next((f for f in DEPTH_FIELDS if f in body), None)
    if form is not None:
        check_fields(body, DEPTH_FIELDS[form], field, f"a depth map in {form}")
    if form == "f32":
        shape = body.get("shape")
        if (not isinstance(shape, list) or len(shape) != 2
                or not all(type(v) is int and 0 < v <= MAX_IMAGE_SIDE for v in shape)):  # JSON true is no size
            raise RequestError(f"{field}.shape", f"must be [H, W], two positive integers up to {MAX_IMAGE_SIDE}")
        (budget or PixelBudget()).take(shape[1], shape[0], field)
        raw = _b64(body["f32"], f"{field}.f32") if isinstance(body["f32"], str) else None
        if raw is None or len(raw) != 4 * shape[0] * shape[1]:
            raise RequestError(f"{field}.f32", f"must be base64 of {shape[0]}x{shape[1]} little-endian float32 "
                               f"({4 * shape[0] * shape[1]} bytes)")
        depth = np.frombuffer(raw, dtype="<f4").reshape(shape).astype(np.float32)
    elif form == "png16_mm":
        sub = f"{field}.png16_mm"
        raw = _b64(body["png16_mm"], sub) if isinstance(body["png16_mm"], str) else b""
        try:
            with _open_image(raw, sub, budget, ("PNG",)) as im:
                if im.mode not in ("I;16", "I;16B", "I"):
                    raise RequestError(sub, f"must be a 16-bit PNG, got {im.format} {im.mode}")
                depth = np.asarray(im, dtype=np.float32) / 1000.0
        except (UnidentifiedImageError, OSError, Image.DecompressionBombError, SyntaxError, ValueError):
            raise RequestError(sub, "cannot be decoded as a 16-bit PNG") from None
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


def decode_goal(body: Any, size: Any, field: str = "goal", budget: PixelBudget | None = None) -> Goal:
    if body is None:
        raise RequestError(field, "missing")
    kind = _get(body, "kind", f"{field}.kind", str)
    if kind not in GOAL_KINDS:
        raise RequestError(f"{field}.kind", f"must be one of {', '.join(GOAL_KINDS)}, got {shown(kind)}")
    check_fields(body, ("kind", kind), field, f"{'an' if kind == 'image' else 'a'} {kind} goal")
    if kind == "image":
        return Goal(kind, decode_image(_get(body, "image", f"{field}.image", str), size, f"{field}.image", budget))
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


def decode_observation(body: Any, size: Any, field: str = "observation", pose_required: bool = False,
                       budget: PixelBudget | None = None) -> Observation:
    if body is None:
        raise RequestError(field, "missing")
    image = _get(body, "image", f"{field}.image", str)
    check_fields(body, OBSERVATION_FIELDS, field, "an observation")
    depth = body.get("depth") if isinstance(body, dict) else None
    pose = body.get("pose") if isinstance(body, dict) else None
    if pose is None and pose_required:
        raise RequestError(f"{field}.pose", "missing (the robot's odometry pose [x, y, yaw])")
    budget = budget or PixelBudget()
    return Observation(rgb=decode_image(image, size, f"{field}.image", budget),
                       depth=None if depth is None else decode_depth(depth, size, f"{field}.depth", budget),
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
