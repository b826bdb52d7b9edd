import pytest

from navwm_cli.config import Config, config_to_dict, load_config
from navwm_cli.errors import ConfigError


def test_defaults_and_named_files():
    assert load_config().robot.image_size == 64
    paper = load_config("paper")
    assert paper.robot.image_size == 128 and paper.data.sampling == "random"
    assert load_config("cpu-tiny").robot.image_size == 64


def test_overrides_are_typed_and_applied_in_order():
    c = load_config("cpu-tiny", ["collect.trajectories=7", "robot.fov_deg=75", "collect.trajectories=9"])
    assert c.collect.trajectories == 9
    assert c.robot.fov_deg == 75.0 and isinstance(c.robot.fov_deg, float)  # int widened to float


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("collect.trajectorie=5", "unknown config key 'collect.trajectorie'; did you mean 'collect.trajectories'?"),
        ("colect.trajectories=5", "did you mean 'collect'?"),
        ("collect.trajectories=abc", "collect.trajectories: got 'abc' (str), expected int"),
        ("collect.trajectories=2.5", "collect.trajectories: got 2.5 (float), expected int"),
        ("data.sampling=sideways", "data.sampling: got 'sideways' (str), expected 'uniform' | 'random'"),
        ("data.normalize=3", "data.normalize: got 3 (int), expected bool"),
        ("robot.image_size=0", "robot.image_size: got 0, must be between 8 and 2048 pixels"),
        ("robot.fov_deg=200", "robot.fov_deg: got 200.0, must lie strictly between 0 and 180 degrees"),
        ("robot=5", "robot: got 5 (int), expected RobotConfig"),
        ("collect.trajectories", "expected KEY=VALUE"),
    ],
)
def test_bad_overrides_name_the_key(override, message):
    with pytest.raises(ConfigError) as exc:
        load_config(None, [override])
    assert message in str(exc.value)


def test_unknown_key_in_file_names_file_and_path(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("collect:\n  trajectoris: 3\n")
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert str(p) in str(exc.value) and "collect.trajectoris" in str(exc.value)
    assert "did you mean 'collect.trajectories'" in str(exc.value)


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")
    p = tmp_path / "broken.yaml"
    p.write_text("robot: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(p)


def test_round_trip_through_dict():
    c = load_config("paper")
    d = config_to_dict(c)
    assert d["robot"]["image_size"] == 128
    assert isinstance(Config(), Config)


def test_another_codec_starts_from_its_own_options():
    """The pixel codec's default options are not merged into another codec's (they are unknown there)."""
    paper = load_config("paper")
    assert paper.model.codec == "sd-vae" and paper.model.codec_options == {"pretrained": "stabilityai/sd-vae-ft-ema"}
    c = load_config(None, ["model.codec=taesd"])
    assert c.model.codec_options == {}
    assert load_config(None, ["model.codec_options={with_depth: false}"]).model.codec_options == {"factor": 4, "with_depth": False}
