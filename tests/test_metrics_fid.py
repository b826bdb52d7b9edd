"""FID: pytorch-fid parity (features and distance), hand-checked Fréchet distances, weight loading."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from navwm_cli.metrics import MetricError, testdata
from navwm_cli.metrics.fid import frechet_distance, frechet_distance_features, inception_features, statistics
from navwm_cli.metrics.inception import find_inception_weights, load_inception
from navwm_cli.metrics.testdata import INCEPTION_FILE, image_sets, random_inception_state_dict, save_inception_weights

FIXTURE = Path(__file__).parent / "fixtures" / "fid_reference.json"


@pytest.fixture(scope="module")
def ref():
    return json.loads(FIXTURE.read_text())


@pytest.fixture(scope="module")
def net(ref, tmp_path_factory):
    return load_inception(save_inception_weights(tmp_path_factory.mktemp("fid"), seed=ref["seed"]))


@pytest.fixture(scope="module")
def features(ref, net):
    seed = ref["seed"]
    sets = {"a": image_sets(seed=seed, n=4, size=64)[0], "b": image_sets(seed=seed + 1, n=4, size=96)[1]}
    assert {k: (len(v), v.shape[1]) for k, v in sets.items()} == {r["set"]: (r["images"], r["side"]) for r in ref["sets"]}
    return {k: inception_features(v, net, batch_size=3) for k, v in sets.items()}  # batches of 3: 3 + 1


def test_features_equal_pytorch_fid(ref, features):
    proj = testdata.fid_projection_matrix(ref["seed"])
    for row in ref["sets"]:
        f = features[row["set"]]
        assert f.shape == (row["images"], 2048)
        np.testing.assert_allclose(f[:, : testdata.FID_HEAD], row["head"], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(f @ proj, row["projections"], rtol=1e-4, atol=1e-4)
    assert not np.allclose(features["a"][0], features["a"][1])  # the images differ, so do their features


def test_fid_equals_pytorch_fid(ref, features):
    a, b = features["a"], features["b"]
    assert frechet_distance_features(a, b) == pytest.approx(ref["fid_a_b"], rel=1e-5)
    assert frechet_distance_features(a, a) == pytest.approx(0.0, abs=1e-8)
    x, y = testdata.fid_gaussian_case(ref["seed"])
    want = ref["frechet_gaussian_16d"]  # full-rank covariances: scipy's sqrtm is accurate here
    assert frechet_distance(*statistics(x), *statistics(y)) == pytest.approx(want, rel=1e-9)
    assert frechet_distance_features(x, y) == pytest.approx(want, rel=1e-9)


def test_frechet_distance_hand_checked():
    rng = np.random.default_rng(0)
    x = rng.random((50, 6))
    shift = np.array([1.0, -2.0, 0.5, 0.0, 0.0, 3.0])
    assert frechet_distance_features(x, x + shift) == pytest.approx(float(shift @ shift), rel=1e-10)  # same covariance
    # diagonal (commuting) covariances: |mu1 - mu2|^2 + sum (sqrt(a) - sqrt(b))^2
    a, b = np.array([1.0, 4.0, 9.0]), np.array([4.0, 4.0, 1.0])
    mu1, mu2 = np.zeros(3), np.array([0.0, 3.0, 4.0])
    want = 25.0 + (1 - 2) ** 2 + 0 + (3 - 1) ** 2
    assert frechet_distance(mu1, np.diag(a), mu2, np.diag(b)) == pytest.approx(want, rel=1e-12)
    # singular covariances (fewer samples than dimensions) stay finite and agree between the two routes
    p, q = rng.random((5, 40)), rng.random((7, 40)) + 0.1
    assert frechet_distance_features(p, q) == pytest.approx(frechet_distance(*statistics(p), *statistics(q)), rel=1e-6)


def test_frechet_distance_bad_inputs():
    with pytest.raises(MetricError, match="at least 2 feature vectors"):
        frechet_distance_features(np.ones((1, 4)), np.ones((3, 4)))
    with pytest.raises(MetricError, match="4 and 5 dimensions"):
        frechet_distance_features(np.ones((3, 4)), np.ones((3, 5)))
    with pytest.raises(MetricError, match="do not match"):
        frechet_distance(np.zeros(3), np.eye(3), np.zeros(2), np.eye(2))
    with pytest.raises(MetricError, match="uint8 frames"):
        inception_features(np.zeros((2, 8, 8, 3), np.float32), None)


def test_missing_weights_name_the_file_and_where(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    with pytest.raises(MetricError) as exc:
        find_inception_weights()
    msg = str(exc.value)
    assert str(tmp_path / "torch" / "hub" / "checkpoints" / INCEPTION_FILE) in msg and "--inception" in msg
    with pytest.raises(MetricError, match="nowhere.pth"):
        load_inception(tmp_path / "nowhere.pth")
    hub = tmp_path / "torch" / "hub" / "checkpoints"
    hub.mkdir(parents=True)
    sd = random_inception_state_dict(1)
    del sd["Mixed_7c.branch_pool.conv.weight"]
    torch.save(sd, hub / INCEPTION_FILE)
    assert find_inception_weights() == hub / INCEPTION_FILE  # the hub dir is the default place
    with pytest.raises(MetricError, match=r"lacks \['Mixed_7c.branch_pool.conv.weight'\]"):
        load_inception()
    (hub / INCEPTION_FILE).write_bytes(b"not a checkpoint")
    with pytest.raises(MetricError, match="cannot read FID Inception-v3"):
        load_inception()
