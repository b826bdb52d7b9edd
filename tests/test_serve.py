"""`navwm serve`: an episode through the server equals the in-process evaluation; auth; every
malformed request class gets its 4xx naming the field; a client that disconnects mid-session."""

from __future__ import annotations

import base64
import io
import json

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("starlette")
pytest.importorskip("uvicorn")

from navwm_cli.planning import CEM, CEMConfig
from navwm_cli.planning.command import WEIGHT_FREE_IMAGE_SCORER, resolve_scorer
from navwm_cli.planning.models import geometric_model
from navwm_cli.planning.mpc import MPCConfig, run_episode
from navwm_cli.serve.app import ServeConfig, ServeError, create_app, running_server
from navwm_cli.serve.client import NavwmClient, ServerError, observation, point_goal, text_goal
from navwm_cli.serve.protocol import encode_image
from navwm_cli.serve.robot import drive_episode
from navwm_cli.sim import make_env
from navwm_cli.sim.tasks import make_episodes

TOKEN = "test-token-123"
SMALL = {"samples": 8, "iterations": 2, "execute_steps": 4}


def config(**kw) -> ServeConfig:
    return ServeConfig(**{"checkpoint": "warp", "token": TOKEN, **SMALL, **kw})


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
    scorer = resolve_scorer(WEIGHT_FREE_IMAGE_SCORER if task == "image" else "point", task)
    cem = CEM(CEMConfig(samples=8, elites=5, iterations=2))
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
    with pytest.raises(ServeError, match=r"--elites must be between 1 and --samples \(8\), got 9"):
        ServeConfig(checkpoint="warp", token="x", samples=8, elites=9).check()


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
    assert info["model"] == "warp" and info["cem"]["samples"] == 8 and "text" in info["unavailable"]
    assert info["cem"]["elites"] == 5  # min(5, samples) unless --elites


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
       "no-point", "no-text-scorer", "negative-seed", "bool-seed", "short-warm-start", "no-observation"]


@pytest.mark.parametrize("change, status, field", [
    (lambda b: b["observation"].update(image=base64.b64encode(b"\xff\xd8not a jpeg").decode()), 422, "observation.image"),
    (lambda b: b["observation"].update(image="%%%not base64"), 422, "observation.image"),
    (lambda b: b["observation"].update(image=_png_of_size(5000)), 422, "observation.image"),
    (lambda b: b["observation"]["depth"].update(shape=[64, 63]), 422, "observation.depth.f32"),
    (lambda b: b["observation"].update(pose=[0.0, float("nan"), 0.0]), 422, "observation.pose"),
    (lambda b: b["observation"].update(pose=[0.0, 1.0]), 422, "observation.pose"),
    (lambda b: b.update(goal={"kind": "smell", "point": [1, 2]}), 422, "goal.kind"),
    (lambda b: b.update(goal={"kind": "point"}), 422, "goal.point"),
    (lambda b: b.update(goal={"kind": "text", "text": "the sofa"}), 422, "goal.kind"),  # no text scorer here
    (lambda b: b.update(seed=-3), 422, "seed"),
    (lambda b: b.update(seed=True), 422, "seed"),
    (lambda b: b.update(warm_start=[[0, 0]] * 3), 422, "warm_start"),
    (lambda b: b.pop("observation"), 422, "observation"),
], ids=BAD)
def test_every_malformed_request_gets_a_4xx_naming_its_field(client, env, change, status, field):
    body = good_body(env)
    change(body)
    r = client.post("/v1/plan", content=json.dumps(body), headers={**auth(), "content-type": "application/json"})
    assert r.status_code == status, r.text
    assert r.json()["error"]["field"] == field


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
    assert scorers["point"] == "point" and "latent-l2" in scorers["image"] and "clearance" in scorers["image"]
