"""Every request decoder of `navwm serve` under Hypothesis (JSON bodies, WebSocket messages,
images, depth arrays, routes): each input is decoded or refused with a RequestError 4xx, never
another exception; the linear JSON scanner agrees with the parser; and decoding time at most about
triples when an adversarial input doubles (the families of ``benchmarks/parse_scaling.py``)."""

from __future__ import annotations

import base64
import importlib.util
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from PIL import Image

from navwm_cli.config import PlanningSection
from navwm_cli.errors import NavwmError
from navwm_cli.serve.app import Planner, RobotSession, ServeConfig, Timer
from navwm_cli.serve.protocol import (
    MAX_JSON_DEPTH,
    MAX_JSON_ITEMS,
    MAX_NUMBER_CHARS,
    PixelBudget,
    RequestError,
    decode_depth,
    decode_image,
    decode_route,
    encode_depth,
    parse_json,
    scan_json,
)

FUZZ = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SIZE = 64


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner(ServeConfig(checkpoint="warp", token="fuzz", planning=PlanningSection(samples=4, iterations=1)))


def _encoded(im: Image.Image, fmt: str, **kw: Any) -> bytes:
    buf = io.BytesIO()
    im.save(buf, format=fmt, **kw)
    return buf.getvalue()


_RNG = np.random.default_rng(0)
PNG = _encoded(Image.fromarray(_RNG.integers(0, 255, (48, 40, 3), dtype=np.uint8)), "PNG")
JPEG = _encoded(Image.fromarray(_RNG.integers(0, 255, (40, 48, 3), dtype=np.uint8)), "JPEG")
PNG16 = _encoded(Image.fromarray(_RNG.integers(0, 6000, (32, 32), dtype=np.uint16)), "PNG")
SEEDS = (PNG, JPEG, PNG16, b"GIF89a\x01\x00\x01\x00", b"")


@st.composite
def image_bytes(draw: Any) -> bytes:
    """A real PNG, JPEG or 16-bit PNG, cut short and with bytes overwritten, or random bytes."""
    raw = bytearray(draw(st.sampled_from(SEEDS)) if draw(st.booleans()) else draw(st.binary(max_size=200)))
    if raw and draw(st.booleans()):
        raw = raw[: draw(st.integers(0, len(raw)))]
    for _ in range(draw(st.integers(0, 4)) if raw else 0):
        raw[draw(st.integers(0, len(raw) - 1))] = draw(st.integers(0, 255))
    return bytes(raw)


def b64(raw: bytes) -> str:
    return base64.b64encode(raw).decode()


b64_images = image_bytes().map(b64)
texts = st.text(max_size=12)
scalars = st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats() | texts
json_values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(texts, inner, max_size=4),
                           max_leaves=12)
junk = json_values | b64_images | st.sampled_from([float("nan"), float("inf"), True, "1", -1, 2**31, [], {}])

# Well-formed parts (the decoders then reach their deepest checks), which mutated() then breaks.
good_images = st.sampled_from([PNG, JPEG]).map(b64)
images = st.one_of(good_images, good_images, good_images, b64_images)  # mostly decodable
poses = st.lists(st.floats(-5, 5), min_size=3, max_size=3)
depths = st.one_of(
    st.builds(lambda h, w, v: encode_depth(np.full((h, w), v, np.float32)), st.integers(1, 70), st.integers(1, 70),
              st.floats(0, 5, width=32)),
    st.fixed_dictionaries({"png16_mm": st.sampled_from([PNG16]).map(b64) | b64_images}))
observations = st.fixed_dictionaries({"image": images}, optional={"depth": depths, "pose": poses})
goals = st.one_of(
    st.fixed_dictionaries({"kind": st.just("point"), "point": st.lists(st.floats(-5, 5), min_size=2, max_size=2)}),
    st.fixed_dictionaries({"kind": st.just("image"), "image": images}),
    st.fixed_dictionaries({"kind": st.just("text"), "text": st.sampled_from(["the red sofa", "a door", "zzz qqq"])}))
plan_bodies_valid = st.fixed_dictionaries(
    {"observation": observations, "goal": goals},
    optional={"seed": st.integers(0, 2**31 - 1),
              "warm_start": st.lists(st.lists(st.floats(-1, 1), min_size=2, max_size=2), min_size=11, max_size=11)})
goal_messages_valid = st.fixed_dictionaries({"goal": goals}, optional={"seed": st.integers(0, 9),
                                                                        "route": st.lists(images, max_size=2)})
step_messages_valid = st.fixed_dictionaries({"observation": st.fixed_dictionaries(
    {"image": images, "depth": depths, "pose": st.just([0.0, 0.0, 0.0])})})


@st.composite
def mutated(draw: Any, valid: Any) -> Any:
    """A well-formed value with 0 to 2 faults: a part replaced by junk, a field dropped, a field added."""
    value = json.loads(json.dumps(draw(valid)))
    for _ in range(draw(st.sampled_from([0, 0, 1, 1, 2]))):
        places: list[tuple[Any, Any]] = []
        stack = [value]
        while stack:
            node = stack.pop()
            keys = list(node) if isinstance(node, dict) else range(len(node)) if isinstance(node, list) else []
            for key in keys:
                places.append((node, key))
                stack.append(node[key])
        if not places:
            break
        node, key = draw(st.sampled_from(places))
        action = draw(st.sampled_from(["junk", "drop", "add"]))
        if action == "junk":
            node[key] = draw(junk)
        elif action == "drop":
            node.pop(key)
        elif isinstance(node, dict):
            node[draw(st.sampled_from(["samples", "iterations", "cem", "execute_steps", "imag", ""]) | texts)] = 0
    return value


plan_bodies = mutated(plan_bodies_valid) | json_values
session_goals = mutated(goal_messages_valid)
session_messages = st.one_of(session_goals, *[mutated(step_messages_valid)] * 3, st.text(max_size=30))


def refused_as_4xx(error: Exception) -> None:
    """What the server answers with a 4xx (RequestError) or maps to one (any other NavwmError: 422)."""
    event(f"refused: {getattr(error, 'field', type(error).__name__).split('[')[0]}")
    if isinstance(error, RequestError):
        assert 400 <= error.status < 500 and error.field, error
        assert len(error.message) <= 241, error.message
        json.dumps(error.reply(), ensure_ascii=False).encode("utf-8")  # the reply can be sent (no lone surrogate)
    else:
        assert isinstance(error, NavwmError), f"{type(error).__name__}: {error}"


@FUZZ
@given(plan_bodies)
def test_a_plan_body_is_decoded_or_refused_with_a_4xx(planner, body):
    try:
        request = planner.decode_plan_request(json.dumps(body).encode())
    except Exception as e:
        refused_as_4xx(e)
        return
    event("decoded")
    assert request.observation.rgb.shape == (SIZE, SIZE, 3) and np.all(np.isfinite(request.observation.pose))
    assert set(body) <= {"observation", "goal", "seed", "warm_start", "world_pose"}


@settings(FUZZ, max_examples=60)
@given(session_goals, st.lists(session_messages, max_size=2))
def test_websocket_messages_are_answered_or_refused_with_a_4xx(planner, first, messages):
    robot = RobotSession()
    for message in [first, *messages]:
        try:
            reply = planner.session_message(robot, message if isinstance(message, str) else json.dumps(message), Timer())
        except Exception as e:
            refused_as_4xx(e)
            continue
        event("answered: " + ("started" if reply.get("session") == "started" else "a plan"))
        assert reply.get("session") == "started" or len(reply["commands"]) == 11, reply


@FUZZ
@given(image_bytes(), st.integers(1, 80))
def test_images_decode_to_the_models_frames_or_are_refused(raw, size):
    try:
        rgb = decode_image(base64.b64encode(raw).decode(), size, "observation.image")
    except RequestError as e:
        refused_as_4xx(e)
        return
    assert rgb.shape == (size, size, 3) and rgb.dtype == np.uint8


@FUZZ
@given(mutated(depths) | json_values)
def test_depth_decodes_to_finite_metres_or_is_refused(body):
    try:
        depth = decode_depth(body, SIZE, "observation.depth")
    except RequestError as e:
        refused_as_4xx(e)
        return
    assert depth.shape == (SIZE, SIZE) and depth.dtype == np.float32 and np.all(np.isfinite(depth) & (depth >= 0))


@FUZZ
@given(mutated(st.lists(images, max_size=4)) | json_values, st.integers(0, 4))
def test_routes_decode_frame_by_frame_or_are_refused(route, max_frames):
    try:
        frames = decode_route(route, SIZE, PixelBudget(), max_frames)
    except RequestError as e:
        refused_as_4xx(e)
        return
    assert len(frames) <= max_frames and all(f.shape == (SIZE, SIZE, 3) for f in frames)


# ---- The linear scanner against the parser ----


def reference(text: bytes) -> tuple[Any, int, int, int] | None:
    """The parser's own reading: (value, depth, longest number, items), or None where it is not JSON."""
    longest = [0]

    def number(kind: type) -> Any:
        def parse(s: str) -> Any:
            longest[0] = max(longest[0], len(s))
            return kind(s)
        return parse

    try:
        value = json.loads(text, parse_int=number(int), parse_float=number(float))
    except (ValueError, RecursionError):
        return None
    depth, items, stack = 0, 1, [(value, 0)]
    while stack:
        node, level = stack.pop()
        if isinstance(node, dict | list):
            children = list(node.values()) if isinstance(node, dict) else node
            depth, items = max(depth, level + 1), items + max(len(children) - 1, 0)
            stack.extend((c, level + 1) for c in children)
    return value, depth, longest[0], items


#: Text made of what JSON is made of (no N or I: NaN is never equal to itself).
JSONISH = st.lists(st.sampled_from([*'[]{}",:\\ 0123456789eE.-+tfnrulsa', "\\u00e9", "\\\\", '\\"', "é"]),
                   max_size=60).map("".join)


def formatted(value: Any, indent: int | None, ascii_only: bool) -> bytes:
    return json.dumps(value, indent=indent, ensure_ascii=ascii_only).encode("utf-8", "surrogatepass")


finite_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False)
                             | st.text(max_size=12),
                             lambda inner: st.lists(inner, max_size=4) | st.dictionaries(texts, inner, max_size=4),
                             max_leaves=20)


@FUZZ
@given(finite_values, st.sampled_from([None, 0, 2]), st.booleans())
def test_the_scanner_measures_what_the_parser_reads(value, indent, ascii_only):
    """On valid JSON the scan is exact: the same depth, longest number and items as the parse.
    (NaN and Infinity are left out: the scan counts the sign of -Infinity as a number of one character.)"""
    text = formatted(value, indent, ascii_only)
    parsed, depth, longest, items = reference(text)
    shape = scan_json(text)
    assert shape.balanced and (shape.depth, shape.longest_number, shape.items) == (depth, longest, items), text
    assert parse_json(text) == parsed  # within every limit: the request parses as the parser reads it


@FUZZ
@given(JSONISH | st.binary(max_size=40).map(bytes.hex) | st.binary(max_size=40).map(lambda b: b.decode("latin-1")))
def test_parse_json_accepts_exactly_the_json_within_its_limits(text):
    raw = text.encode("utf-8", "surrogatepass")
    expected = reference(raw)
    try:
        value = parse_json(raw)
    except RequestError as e:
        assert e.status in (400, 422) and e.field, e
        if expected is not None:  # valid JSON: refused only for a limit or a repeated key
            _, depth, longest, items = expected
            assert (depth > MAX_JSON_DEPTH or longest > MAX_NUMBER_CHARS or items > MAX_JSON_ITEMS
                    or "more than once" in e.message), (text, e)
        return
    assert expected is not None and json.dumps(value) == json.dumps(expected[0]), text  # NaN is not equal to NaN


def test_repeated_keys_are_named_where_they_are():
    with pytest.raises(RequestError) as e:
        parse_json(b'{"observation": {"depth": {"f32": "", "shape": [1, 1], "f32": ""}}}')
    assert e.value.status == 422 and e.value.field == "observation.depth" and "'f32'" in e.value.message
    with pytest.raises(RequestError) as e:
        parse_json('{"seed": 1, "seed": 2}', "message")
    assert e.value.field == "message" and "'seed' more than once" in e.value.message


# ---- Scaling: doubling an adversarial input at most about triples the time ----


def _scaling_families() -> Any:
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "parse_scaling.py"
    spec = importlib.util.spec_from_file_location("parse_scaling", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SCALING = _scaling_families()


@pytest.mark.parametrize("path", ["body", "message"])
@pytest.mark.parametrize("family", list(SCALING.FAMILIES))
def test_decoding_time_at_most_about_triples_when_an_adversarial_input_doubles(planner, family, path):
    """CPU time of the decoding thread at 128 KiB, 256 KiB, 512 KiB and 1 MiB (best of 5 rounds):
    linear work about doubles a doubling, quadratic work quadruples it; judged over the three
    doublings together, as one doubling alone can jump past 3 when the arrays outgrow a cache.
    A 16 KiB probe comes first, so quadratic work fails in seconds (the old parser took 1.8 s there)."""
    if path == "body":
        decode = planner.decode_plan_request
    else:
        def decode(raw: bytes) -> Any:
            return planner.session_message(RobotSession(), raw.decode("utf-8", "surrogatepass"), Timer())
    build = SCALING.FAMILIES[family]
    (probe,) = SCALING.decode_seconds(decode, [build(16 << 10)], rounds=1)
    assert probe < 0.25, f"{family}: 16 KiB took {probe:.2f} s"
    seconds = SCALING.decode_seconds(decode, [build(n << 10) for n in (128, 256, 512, 1024)], rounds=5)
    per_doubling = (seconds[-1] / seconds[0]) ** (1 / 3)
    assert per_doubling <= 3.0, (family, seconds, per_doubling)
