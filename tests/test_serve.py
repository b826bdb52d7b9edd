"""`navwm serve`: an episode through the server equals the in-process evaluation; auth; every
malformed request class gets its 4xx naming the field; a client that disconnects mid-session."""

from __future__ import annotations

import base64
import io
import json
from dataclasses import fields, replace

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("starlette")
pytest.importorskip("uvicorn")

from navwm_cli.config import PlanningSection
from navwm_cli.planning import CEM, CEMConfig
from navwm_cli.planning.command import WEIGHT_FREE_IMAGE_SCORER, resolve_scorer
from navwm_cli.planning.models import geometric_model
from navwm_cli.planning.mpc import MPCConfig, run_episode
from navwm_cli.serve.app import Planner, ServeConfig, ServeError, create_app, running_server
from navwm_cli.serve.client import NavwmClient, ServerError, observation, point_goal, text_goal
from navwm_cli.serve.protocol import decode_goal, decode_observation, encode_image
from navwm_cli.serve.robot import drive_episode, episode_goal_message
from navwm_cli.sim import make_env
from navwm_cli.sim.tasks import make_episodes

from .helpers import navwm

TOKEN = "test-token-123"
SMALL = {"samples": 8, "iterations": 2, "execute_steps": 4}


def config(**kw) -> ServeConfig:
    """A ServeConfig on ``warp``; planning keys (samples, iterations, wm_mean...) go to its planning section."""
    keys = {f.name for f in fields(PlanningSection)}
    planning = replace(kw.pop("planning", PlanningSection()), **{**SMALL, **{k: kw.pop(k) for k in list(kw) if k in keys}})
    return ServeConfig(**{"checkpoint": "warp", "token": TOKEN, "planning": planning, **kw})


@pytest.fixture(scope="module")
def env():
    e = make_env("apartment-3", image_size=64)
    yield e
    e.close()


def frame(env, size=64) -> np.ndarray:
    return env.render().rgb if size == 64 else np.zeros((size, size, 3), np.uint8)


@pytest.mark.parametrize("task", ["point", "image"])
def test_an_episode_through_the_server_equals_the_in_process_evaluation(env, task):
    episode = make_episodes(env.spec, task, 1, seed=2, min_geodesic=1.5, max_geodesic=3.0)[0]
    scorer = resolve_scorer(WEIGHT_FREE_IMAGE_SCORER if task == "image" else PlanningSection().point_scorer, task)
    cem = CEM(CEMConfig(samples=8, elites=4, iterations=2))  # the server: min(4, samples) elites
    record, trajectory = run_episode(env, episode, geometric_model("warp", env.robot), scorer, cem,
                                     MPCConfig(execute_steps=4, max_steps=12), seed=5)
    with running_server(config()) as url:
        client = NavwmClient(url, token=TOKEN)
        served = drive_episode(client, env, episode, seed=5, execute_steps=4, max_steps=12)
        client.close()
    assert served["steps"] == record.steps and served["plan_steps"] == record.plan_steps
    np.testing.assert_array_equal(served["trajectory"], trajectory)  # bit for bit: PNG frames, exact depth


def test_the_server_refuses_to_start_without_auth_or_off_loopback():
    with pytest.raises(ServeError, match="no auth token"):
        ServeConfig(checkpoint="warp").check()
    with pytest.raises(ServeError, match="loopback"):
        ServeConfig(checkpoint="warp", no_auth=True, host="0.0.0.0").check()
    ServeConfig(checkpoint="warp", no_auth=True, host="127.0.0.1").check()
    with pytest.raises(ServeError, match="--scene"):
        ServeConfig(checkpoint="oracle", token="x").check()
    with pytest.raises(ServeError, match=r"planning.elites must be >= 1, got 0"):
        ServeConfig(checkpoint="warp", token="x", planning=PlanningSection(samples=8, elites=0)).check()
    r = navwm("serve", "--checkpoint", "warp", "--no-auth", "--samples", "8", "--elites", "9", check=False)
    assert r.returncode == 1 and "elites must be between 1 and samples (8), got 9" in r.stderr


@pytest.fixture(scope="module")
def client():
    from starlette.testclient import TestClient

    app = create_app(config(max_body_bytes=200_000))
    with TestClient(app) as c:
        yield c


def auth(token: str = TOKEN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def good_body(env) -> dict:
    obs = env.render()
    return {"observation": observation(obs.rgb, [0, 0, 0], obs.depth), "goal": point_goal(1.0, 0.3), "seed": 1}


def test_auth_refusals(client, env):
    assert client.get("/healthz").json() == {"ok": True}  # liveness needs no token
    for headers in ({}, auth("wrong"), {"Authorization": TOKEN}):
        r = client.post("/v1/plan", json=good_body(env), headers=headers)
        assert r.status_code == 401 and r.json()["error"]["field"] == "authorization"
        assert client.get("/v1/info", headers=headers).status_code == 401
    from starlette.websockets import WebSocketDisconnect

    with pytest.raises(WebSocketDisconnect) as closed, client.websocket_connect("/v1/session") as ws:
        ws.receive_text()
    assert closed.value.code == 1008
    info = client.get("/v1/info", headers=auth()).json()
    assert info["model"] == "warp" and info["cem"]["samples"] == 8 and info["unavailable"] == {}
    assert "textimage" in info["scorers"]["text"]  # language goals with the shipped encoder, no downloads
    assert info["cem"]["elites"] == 4  # min(4, samples) unless --elites (the planner's defaults)
    assert ServeConfig().planning == PlanningSection()  # the planner's settings come from one place


def test_a_good_plan(client, env):
    r = client.post("/v1/plan", json=good_body(env), headers=auth())
    assert r.status_code == 200, r.text
    body = r.json()
    assert np.asarray(body["commands"]).shape == (11, 2) and np.asarray(body["waypoints"]).shape == (11, 3)
    assert body["command"] == body["commands"][0] and body["timing"]["plan_s"] > 0
    warm = client.post("/v1/plan", json={**good_body(env), "warm_start": body["commands"]}, headers=auth())
    assert warm.status_code == 200


def test_a_text_goal_through_the_server_plans_with_a_vlm_scorer(env, tmp_path):
    """The text scorer the server builds from its spec (a tiny random SigLIP, loaded from a folder
    the real way): /v1/info lists it as available, and a text goal plans over HTTP and over a session."""
    from starlette.testclient import TestClient

    testing = pytest.importorskip("navwm_vlm.testing")
    folder = testing.build("siglip", tmp_path / "tiny-siglip")
    app = create_app(config(scorers={"image": None, "point": "point", "text": f"siglip:model_path={folder}"}))
    obs = env.render()
    with TestClient(app) as c:
        info = c.get("/v1/info", headers=auth()).json()
        assert "text" not in info["unavailable"] and "siglip" in info["scorers"]["text"]
        body = {"observation": observation(obs.rgb, [0, 0, 0], obs.depth), "goal": text_goal("the red sofa"),
                "seed": 1}
        r = c.post("/v1/plan", json=body, headers=auth())
        assert r.status_code == 200, r.text
        assert np.asarray(r.json()["commands"]).shape == (11, 2) and r.json()["cost"] is not None
        again = c.post("/v1/plan", json=body, headers=auth()).json()
        assert again["commands"] == r.json()["commands"]  # seeded: the same plan
        with c.websocket_connect("/v1/session", headers=auth()) as ws:
            ws.send_text(json.dumps({"goal": text_goal("the red sofa"), "seed": 1}))
            assert ws.receive_json()["session"] == "started"
            ws.send_text(json.dumps({"observation": observation(obs.rgb, [0, 0, 0], obs.depth)}))
            reply = ws.receive_json()
        assert reply["plan_step"] == 1 and np.asarray(reply["commands"]).shape == (11, 2), reply


def _png_of_size(side: int) -> str:
    buf = io.BytesIO()
    Image.new("RGB", (side, side)).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode()


BAD = ["bad-jpeg", "bad-base64", "too-large", "depth-size", "nan-pose", "short-pose", "unknown-goal-kind",
       "no-point", "unknown-words", "negative-seed", "bool-seed", "short-warm-start", "no-observation",
       "unknown-samples", "unknown-iterations-and-cem", "unknown-in-observation", "other-kinds-field",
       "two-depth-forms", "unknown-in-depth"]


@pytest.mark.parametrize("change, status, field", [
    (lambda b: b["observation"].update(image=base64.b64encode(b"\xff\xd8not a jpeg").decode()), 422, "observation.image"),
    (lambda b: b["observation"].update(image="%%%not base64"), 422, "observation.image"),
    (lambda b: b["observation"].update(image=_png_of_size(5000)), 422, "observation.image"),
    (lambda b: b["observation"]["depth"].update(shape=[64, 63]), 422, "observation.depth.f32"),
    (lambda b: b["observation"].update(pose=[0.0, float("nan"), 0.0]), 422, "observation.pose"),
    (lambda b: b["observation"].update(pose=[0.0, 1.0]), 422, "observation.pose"),
    (lambda b: b.update(goal={"kind": "smell", "point": [1, 2]}), 422, "goal.kind"),
    (lambda b: b.update(goal={"kind": "point"}), 422, "goal.point"),
    (lambda b: b.update(goal={"kind": "text", "text": "zzz qqq"}), 422, "goal.text"),  # no word the encoder knows
    (lambda b: b.update(seed=-3), 422, "seed"),
    (lambda b: b.update(seed=True), 422, "seed"),
    (lambda b: b.update(warm_start=[[0, 0]] * 3), 422, "warm_start"),
    (lambda b: b.pop("observation"), 422, "observation"),
    # Unknown fields were ignored, so a client's misspelt or unsupported option was never reported.
    (lambda b: b.update(samples=64), 422, "samples"),
    (lambda b: b.update(iterations=3, cem={"samples": 8}), 422, "iterations"),
    (lambda b: b["observation"].update(execute_steps=2), 422, "observation.execute_steps"),
    (lambda b: b["goal"].update(image=encode_image(np.zeros((8, 8, 3), np.uint8))), 422, "goal.image"),
    (lambda b: b["observation"]["depth"].update(png16_mm=""), 422, "observation.depth.png16_mm"),
    (lambda b: b["observation"]["depth"].update(dtype="f32"), 422, "observation.depth.dtype"),
], ids=BAD)
def test_every_malformed_request_gets_a_4xx_naming_its_field(client, env, change, status, field):
    body = good_body(env)
    change(body)
    r = client.post("/v1/plan", content=json.dumps(body), headers={**auth(), "content-type": "application/json"})
    assert r.status_code == status, r.text
    assert r.json()["error"]["field"] == field


@pytest.mark.parametrize("text, field", [
    ('{"seed": 1, "goal": {"kind": "point", "point": [1, 0]}, "seed": 2}', "body"),
    ('{"observation": {"image": "", "pose": [0, 0, 0], "pose": [1, 1, 1]}}', "observation"),
], ids=["top-level", "in-observation"])
def test_a_repeated_json_key_is_refused_naming_where(client, text, field):
    """A repeated key silently took the last value (a proxy or a log reading the first would disagree)."""
    r = client.post("/v1/plan", content=text.encode(), headers={**auth(), "content-type": "application/json"})
    assert r.status_code == 422 and r.json()["error"]["field"] == field, r.text
    assert "more than once" in r.json()["error"]["message"]


def test_echoed_client_text_is_cut_short(client, env):
    body = good_body(env)
    body["goal"] = {"kind": "text", "text": "zzz " * 250}  # 1000 characters, no word the encoder knows
    error = client.post("/v1/plan", json=body, headers=auth()).json()["error"]
    assert error["field"] == "goal.text" and error["message"].count("zzz") <= 9, error  # was all 250
    body["goal"] = {"kind": "k" * 100_000}
    error = client.post("/v1/plan", json=body, headers=auth()).json()["error"]
    assert error["field"] == "goal.kind" and len(error["message"]) < 120, error
    text = json.dumps(good_body(env))[:-1] + ', "\\ud800' + "x" * 5000 + '": 1}'  # a key with a lone surrogate
    r = client.post("/v1/plan", content=text.encode(), headers={**auth(), "content-type": "application/json"})
    assert r.status_code == 422 and r.json()["error"]["field"].startswith('body["\\ud800xxx'), r.text
    assert len(r.json()["error"]["field"]) < 60


def test_oversized_and_non_json_bodies(client):
    r = client.post("/v1/plan", content=b"x" * 300_000, headers=auth())
    assert r.status_code == 413 and r.json()["error"]["field"] == "body"
    r = client.post("/v1/plan", content=b"{not json", headers=auth())
    assert r.status_code == 400 and r.json()["error"]["field"] == "body"
    r = client.post("/v1/plan", content=b"[1, 2]", headers=auth())
    assert r.status_code == 422 and r.json()["error"]["field"] == "body"


def test_a_websocket_session_keeps_its_state_and_names_bad_messages(client, env):
    with client.websocket_connect("/v1/session", headers=auth()) as ws:
        ws.send_text(json.dumps({"observation": observation(frame(env), [0, 0, 0])}))
        assert ws.receive_json()["error"]["field"] == "goal"  # the first message must start the session
        ws.send_text(json.dumps({"goal": point_goal(1.0, 0.0), "seed": 3}))
        assert ws.receive_json()["session"] == "started"
        ws.send_text("not json")
        assert ws.receive_json()["status"] == 400
        ws.send_text(json.dumps({"goal": point_goal(1.0, 0.0), "samples": 64}))
        reply = ws.receive_json()
        assert reply["status"] == 422 and reply["error"]["field"] == "samples", reply
        obs = env.render()
        ws.send_text(json.dumps({"observation": observation(obs.rgb, None, obs.depth)}))
        assert ws.receive_json()["error"]["field"] == "observation.pose"
        replies = []
        for _ in range(2):
            ws.send_text(json.dumps({"observation": observation(obs.rgb, [0, 0, 0], obs.depth)}))
            replies.append(ws.receive_json())
        assert [r["plan_step"] for r in replies] == [1, 2]  # the session counts its plans (warm start, seeds)


def test_the_server_survives_a_client_that_disconnects_mid_session(env):
    from websockets.sync.client import connect

    with running_server(config()) as url:
        ws = connect(url.replace("http", "ws") + "/v1/session", additional_headers=auth()).__enter__()
        ws.send(json.dumps({"goal": point_goal(1.0, 0.0)}))
        ws.recv()
        obs = env.render()
        ws.send(json.dumps({"observation": observation(obs.rgb, [0, 0, 0], obs.depth)}))
        ws.close()  # gone before its plan comes back
        client = NavwmClient(url, token=TOKEN)
        reply = client.plan(obs.rgb, point_goal(1.0, 0.0), depth=obs.depth, pose=[0, 0, 0])
        assert len(reply["commands"]) == 11
        with pytest.raises(ServerError) as bad:
            client.plan(obs.rgb, {"kind": "smell"})
        assert bad.value.status == 422 and bad.value.field == "goal.kind"
        assert client.info()["sessions"] == 0
        client.close()


def test_the_queue_refuses_with_429_when_full(env):
    """workers=1, queue=0: while one plan runs, a second is refused, never lost silently."""
    import threading

    with running_server(config(queue=0, samples=32, iterations=3)) as url:
        client = NavwmClient(url, token=TOKEN)
        obs = env.render()
        results: list = []

        def one() -> None:
            try:
                results.append(client.plan(obs.rgb, point_goal(1.0, 0.0), depth=obs.depth, pose=[0, 0, 0]))
            except ServerError as e:
                results.append(e)

        threads = [threading.Thread(target=one) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        statuses = sorted(getattr(r, "status", 200) for r in results)
        assert len(results) == 4 and statuses[0] == 200 and 429 in statuses and set(statuses) <= {200, 429}
        client.close()


def test_encode_image_round_trips():
    rgb = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    from navwm_cli.serve.protocol import decode_image

    np.testing.assert_array_equal(decode_image(encode_image(rgb), 64, "x"), rgb)


def test_a_plan_slower_than_the_timeout_answers_503(env):
    from starlette.testclient import TestClient

    with TestClient(create_app(config(timeout_s=0.001))) as c:
        r = c.post("/v1/plan", json=good_body(env), headers=auth())
        assert r.status_code == 503 and r.json()["error"]["field"] == "timeout"
        assert c.get("/v1/info", headers=auth()).json()["timeouts"] == 1


def test_info_names_each_goal_kinds_scorer_spec(client):
    scorers = client.get("/v1/info", headers=auth()).json()["scorers"]
    assert scorers["point"] == "point:felt=true" and "latent-l2" in scorers["image"] and "clearance" in scorers["image"]


# ---- A server a robot can leave running: bounded state, no 500s, close codes, admission first ----


def _png16_header_only(width: int, height: int) -> str:
    """A 16-bit greyscale PNG that declares ``width`` x ``height`` in about 60 bytes (a decompression bomb)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, 16, 0, 0, 0, 0)
    raw = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 3)) + chunk(b"IEND", b"")
    return base64.b64encode(raw).decode()


def _nested(depth: int) -> str:
    return '{"observation": ' + "[" * depth + "]" * depth + "}"


RAW_BAD = {
    "nested-1000": (_nested(1000), 400, "body"),
    "nested-40": (_nested(40), 400, "body"),
    "long-int": ('{"seed": ' + "7" * 5000 + "}", 400, "body"),
    "many-items": ("[" + "0," * 70_000 + "0]", 400, "body"),
    "unterminated-string": ('{"a": "' + '\\"' * 5000, 400, "body"),
}


@pytest.mark.parametrize("name", list(RAW_BAD))
def test_bodies_that_broke_the_parser_get_a_400(client, name):
    text, status, field = RAW_BAD[name]
    r = client.post("/v1/plan", content=text.encode(), headers={**auth(), "content-type": "application/json"})
    assert r.status_code == status, r.text
    assert r.json()["error"]["field"] == field


@pytest.mark.parametrize("change, field", [
    (lambda b: b["observation"]["depth"].update(shape=[True, True]), "observation.depth.shape"),
    (lambda b: b["observation"].update(depth={"png16_mm": _png16_header_only(30000, 30000)}),
     "observation.depth.png16_mm"),
    (lambda b: b["observation"].update(depth={"png16_mm": _png16_header_only(12000, 12000)}),
     "observation.depth.png16_mm"),
], ids=["bool-shape", "png16-bomb", "png16-too-large"])
def test_depth_that_broke_the_decoder_gets_a_422(client, env, change, field):
    body = good_body(env)
    change(body)
    r = client.post("/v1/plan", json=body, headers=auth())
    assert r.status_code == 422, r.text
    assert r.json()["error"]["field"] == field


def test_a_websocket_answers_bad_messages_and_closes_binary_frames_with_1003(client, env):
    from starlette.websockets import WebSocketDisconnect

    with client.websocket_connect("/v1/session", headers=auth()) as ws:
        for text, _status, _field in RAW_BAD.values():
            ws.send_text(text)
            reply = ws.receive_json()
            assert reply["status"] == 400 and reply["error"]["field"] == "message", reply
        ws.send_text(json.dumps({"goal": point_goal(1.0, 0.0)}))
        assert ws.receive_json()["session"] == "started"
        obs = env.render()
        message = {"observation": {**observation(obs.rgb, [0, 0, 0]), "depth": {"f32": "", "shape": [True, True]}}}
        ws.send_text(json.dumps(message))
        assert ws.receive_json()["error"]["field"] == "observation.depth.shape"
        ws.send_text(json.dumps({"observation": observation(obs.rgb, [0, 0, 0], obs.depth)}))
        assert ws.receive_json()["plan_step"] == 1  # the session survived every bad message
        ws.send_bytes(b"\x00\x01")
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_text()
    assert closed.value.code == 1003 and "binary" in closed.value.reason


def _retained_bytes(obj, skip=(), seen=None) -> int:
    """Bytes held by ``obj``'s object graph: numpy arrays by their base buffer (a view pins its whole
    base), containers and instances walked; ``skip`` objects (and torch modules) not counted."""
    import sys

    seen = set() if seen is None else seen
    if id(obj) in seen or any(obj is s for s in skip) or isinstance(obj, type):
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        base = obj
        while isinstance(base.base, np.ndarray):
            base = base.base
        if id(base) in seen and base is not obj:
            return 0
        seen.add(id(base))
        return base.nbytes
    size = sys.getsizeof(obj)
    if isinstance(obj, dict):
        return size + sum(_retained_bytes(v, skip, seen) for v in obj.values())
    if isinstance(obj, list | tuple | set):
        return size + sum(_retained_bytes(v, skip, seen) for v in obj)
    if hasattr(obj, "__dict__") and type(obj).__module__.startswith(("navwm", "tests")):
        return size + _retained_bytes(vars(obj), skip, seen)
    return size


@pytest.mark.parametrize("kind", ["image", "point"])
def test_a_sessions_retained_bytes_do_not_grow_with_its_plans(env, kind):
    planner = Planner(config(samples=8, iterations=2))
    episode = make_episodes(env.spec, kind, 1, seed=4, min_geodesic=2.0, max_geodesic=4.0)[0]
    goal = decode_goal(episode_goal_message(env, episode), 64)
    session = planner.session(goal, seed=0)
    obs = env.render()
    sizes = []
    for plans in (3, 12, 24):
        while session.plan_count < plans:
            planner.plan(session, decode_observation(observation(obs.rgb, [0.01 * session.plan_count, 0, 0], obs.depth),
                                                     64))
        sizes.append(_retained_bytes(session, skip=(planner.model, planner.cem)))
    # What the next plan needs, never a history: flat to within a few small Python objects (the
    # session kept every plan's whole candidate batch: about 6 MB a plan at 16 candidates).
    assert max(sizes) - min(sizes) < 2048, sizes


def test_the_old_session_kept_every_plans_batch():
    """The measure above can fail: a list of plan results whose frames are views of their batch grows."""
    batch = np.zeros((33, 11, 64, 64, 3), np.uint8)
    one, many = [batch[0]], [np.zeros_like(batch)[0] for _ in range(3)]
    assert _retained_bytes(one) >= batch.nbytes and _retained_bytes(many) >= 3 * batch.nbytes


def test_a_scorer_named_by_the_user_that_cannot_be_built_stops_the_server(tmp_path):
    with pytest.raises(ServeError, match=r"the text scorer 'siglip:model_path=.*' cannot be built"):
        create_app(config(scorers={"text": f"siglip:model_path={tmp_path / 'missing'}"}))
    from navwm_cli.config import PlanningSection

    # a default scorer (the planning section's) that cannot be built: its goal kind is unavailable
    planner = Planner(config(planning=PlanningSection(text_scorer=f"siglip:model_path={tmp_path / 'missing'}")))
    assert "text" in planner.unavailable and "text" not in planner.scorers
    from starlette.testclient import TestClient

    with TestClient(create_app(config(), planner)) as c:
        body = {"observation": {"image": encode_image(np.zeros((64, 64, 3), np.uint8))}, "goal": text_goal("a sofa")}
        r = c.post("/v1/plan", json=body, headers=auth())
    assert r.status_code == 422 and r.json()["error"]["field"] == "goal.kind"


def test_sessions_share_the_scorers_networks_and_keep_their_own_memories():
    import torch

    from navwm_cli.scoring.base import episode_copy

    class Scorer:
        def __init__(self):
            self.net, self.memory = torch.nn.Linear(4, 4), []

    prototype = Scorer()
    a, b = episode_copy(prototype), episode_copy(prototype)
    a.memory.append(1)
    assert a.net is prototype.net is b.net and b.memory == [] and prototype.memory == []


def _wait_until(predicate, timeout_s=10.0) -> None:
    import time

    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_websocket_refusals_reach_a_real_client_as_close_codes(env):
    """Over uvicorn (not the test client): a wrong token closes with 1008, a full server with 1013,
    both after the handshake, so a robot can tell them apart; the session limit holds under a rush."""
    import threading

    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    with running_server(config(max_sessions=2)) as url:
        ws_url = url.replace("http", "ws") + "/v1/session"
        with connect(ws_url, additional_headers=auth("wrong")) as ws, pytest.raises(ConnectionClosed) as bad:
            ws.recv(timeout=10)
        assert bad.value.rcvd.code == 1008 and "token" in bad.value.rcvd.reason
        codes: list = []
        opened: list = []
        lock = threading.Lock()

        counted, release = threading.Barrier(7), threading.Event()

        def rush() -> None:
            with connect(ws_url, additional_headers=auth()) as ws:
                try:
                    ws.send(json.dumps({"goal": point_goal(1.0, 0.0)}))
                    started = json.loads(ws.recv(timeout=30))["session"] == "started"
                    with lock:
                        opened.append(started)
                except ConnectionClosed as e:
                    with lock:
                        codes.append(e.rcvd.code)
                counted.wait(timeout=30)
                release.wait(timeout=30)  # the accepted ones stay open until the count is checked

        threads = [threading.Thread(target=rush) for _ in range(6)]
        for t in threads:
            t.start()
        counted.wait(timeout=30)
        client = NavwmClient(url, token=TOKEN)
        sessions = client.info()["sessions"]
        release.set()
        for t in threads:
            t.join()
        assert opened == [True, True] and codes == [1013] * 4 and sessions == 2, (opened, codes, sessions)
        _wait_until(lambda: client.info()["sessions"] == 0)
        client.close()


def test_admission_comes_before_decoding_and_busy_answers_carry_retry_after(env):
    """With the one worker busy and no queue, a request is refused with 429 before it is parsed:
    a body that would be a 422 (bad base64) is a 429 with Retry-After while the server is busy."""
    import threading

    import httpx

    with running_server(config(queue=0, samples=32, iterations=6)) as url:
        client = NavwmClient(url, token=TOKEN)
        obs = env.render()
        busy = threading.Thread(target=client.plan, args=(obs.rgb, point_goal(1.0, 0.0)),
                                kwargs={"depth": obs.depth, "pose": [0, 0, 0]})
        busy.start()
        _wait_until(lambda: _admitted(url) == 1)
        body = good_body(env)
        body["observation"]["image"] = "%%% not base64"
        r = httpx.post(url + "/v1/plan", json=body, headers=auth(), timeout=30)
        assert r.status_code == 429 and r.headers["retry-after"] == "1" and r.json()["error"]["field"] == "queue"
        busy.join()
        r = httpx.post(url + "/v1/plan", json=body, headers=auth(), timeout=30)
        assert r.status_code == 422 and r.json()["error"]["field"] == "observation.image"
        client.close()


def _admitted(url: str) -> int:
    import httpx

    info = httpx.get(url + "/v1/info", headers=auth(), timeout=10).json()
    return int(info["admitted"])


def test_healthz_answers_at_once_while_a_client_sends_a_huge_route(env):
    """The 62-image route of 4096 px PNGs is refused at the message's pixel limit; a route within it
    (three such images, about a second of decoding) is decoded off the event loop. /healthz answers
    within 0.1 s (median; every answer within 0.5 s) throughout."""
    import threading
    import time

    import httpx
    from websockets.sync.client import connect

    big = _png_of_size(4096)
    goal = {"kind": "image", "image": encode_image(frame(env))}
    with running_server(config()) as url:
        ws_url = url.replace("http", "ws") + "/v1/session"
        replies: list = []

        def send(route: list[str]) -> None:
            with connect(ws_url, additional_headers=auth(), max_size=None) as ws:
                ws.send(json.dumps({"goal": goal, "route": route}))
                replies.append(json.loads(ws.recv(timeout=60)))

        for route in ([big] * 62, [big] * 3):
            sender = threading.Thread(target=send, args=(route,))
            sender.start()
            seconds = []
            with httpx.Client(base_url=url, timeout=10) as http:
                while sender.is_alive():
                    t0 = time.perf_counter()
                    assert http.get("/healthz").status_code == 200
                    seconds.append(time.perf_counter() - t0)
                    time.sleep(0.02)
            sender.join()
            # Decoding on the event loop held /healthz for the whole decode (1 s for three images,
            # 20 s for the 62); a loaded test machine adds jitter of its own, hence the two bounds.
            assert seconds and float(np.median(seconds)) < 0.1 and max(seconds) < 0.5, seconds
    refused, started = replies
    assert refused["status"] == 422 and refused["error"]["field"] == "route[4]", refused
    assert started["session"] == "started"


def test_idle_and_slow_connections_are_closed_and_healthz_answers_beside_them():
    """75 connections that never send a request do not make /healthz answer 503, and are closed after
    the header timeout; a body that never arrives in full is a 408, a disconnect mid-body one log line."""
    import socket
    import time

    import httpx

    with running_server(config(header_timeout_s=0.5, body_timeout_s=0.5)) as url:
        host, port = url.rsplit("/", 1)[1].split(":")
        idle = [socket.create_connection((host, int(port))) for _ in range(75)]
        assert httpx.get(url + "/healthz", timeout=5).status_code == 200
        assert httpx.get(url + "/v1/info", headers=auth(), timeout=5).status_code == 200
        time.sleep(1.0)
        for s in idle:
            s.settimeout(5)
            assert s.recv(1) == b""  # closed by the server
            s.close()
        slow = socket.create_connection((host, int(port)))
        slow.sendall(f"POST /v1/plan HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
                     "Content-Type: application/json\r\nContent-Length: 1000\r\n\r\n{\"seed\"".encode())
        slow.settimeout(5)
        answer = ""
        while "}" not in answer:
            answer += slow.recv(4096).decode()
        assert answer.startswith("HTTP/1.1 408") and '"field":"body"' in answer.replace(" ", ""), answer
        slow.close()


def test_a_client_that_disconnects_mid_body_is_one_log_line(caplog):
    import logging
    import socket
    import time

    import httpx

    with caplog.at_level(logging.INFO), running_server(config()) as url:
        host, port = url.rsplit("/", 1)[1].split(":")
        gone = socket.create_connection((host, int(port)))
        gone.sendall(f"POST /v1/plan HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n"
                     "Content-Length: 1000\r\n\r\n{\"se".encode())
        time.sleep(0.2)
        gone.close()
        _wait_until(lambda: any("disconnected" in r.getMessage() for r in caplog.records))
        assert httpx.get(url + "/healthz", timeout=5).status_code == 200
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR], caplog.text
    assert sum("disconnected" in r.getMessage() for r in caplog.records) == 1


def test_a_served_world_model_plans_on_its_posterior_mean_by_default():
    assert Planner(config(checkpoint="shipped")).info()["wm_mean"] is True
    assert Planner(config(checkpoint="shipped", wm_mean=False)).info()["wm_mean"] is False


def test_a_4_3_model_is_served_at_its_own_height_and_width():
    """An RGB-only 48 x 64 model: frames are decoded, goals encoded and plans made at (h, w), not (w, w)."""
    from navwm_cli.serve.app import Timer

    planner = Planner(config(checkpoint="shipped:unet3d-cpu-rgb-apartments", samples=4, iterations=1))
    assert planner.image_size == (48, 64) and planner.info()["image_size"] == "48x64"
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)  # a camera's 4:3 frame, twice the model's size
    body = {"observation": observation(frame), "goal": {"kind": "image", "image": encode_image(frame[::-1])}}
    request = planner.decode_plan_request(json.dumps(body).encode())
    assert request.observation.rgb.shape == (48, 64, 3) and request.goal.value.shape == (48, 64, 3)
    reply = planner.plan_request(json.dumps(body).encode(), Timer())
    assert len(reply["commands"]) == int(planner.model.horizon) and reply["cost"] is not None
