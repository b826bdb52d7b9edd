"""Episode GIF frames (navwm_cli/evaluation/gif.py): upscaled, labelled real | imagined | goal, a caption."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from navwm_cli.evaluation.gif import PAD, SCALE, gif_frame, goal_for_gif

H, W = 16, 20


def frames(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return tuple(rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(3))


def layout(frame: np.ndarray) -> tuple[int, int, int]:
    """(top of the panels, panel height, panel width) from the frame's size."""
    h, w = H * SCALE, W * SCALE
    line = (frame.shape[0] - h) // 2
    assert frame.shape == (2 * line + h, 3 * w + 4 * PAD, 3)
    return line, h, w


def panel(frame: np.ndarray, k: int) -> np.ndarray:
    top, h, w = layout(frame)
    x = PAD + k * (w + PAD)
    return frame[top:top + h, x:x + w]


def test_each_panel_is_its_frame_upscaled_nearest():
    real, imagined, goal = frames()
    out = gif_frame(real, imagined, goal, step=3, cost=0.25)
    assert out.dtype == np.uint8
    for k, src in enumerate((real, imagined, goal)):
        np.testing.assert_array_equal(panel(out, k), src.repeat(SCALE, 0).repeat(SCALE, 1), err_msg=f"panel {k}")


def test_labels_and_caption_are_written_and_say_the_step_and_cost():
    real, imagined, goal = frames()
    out = gif_frame(real, imagined, goal, step=3, cost=0.25)
    top, h, w = layout(out)
    for k in range(3):  # a label over every panel
        x = PAD + k * (w + PAD)
        assert len(np.unique(out[:top, x:x + w].reshape(-1, 3), axis=0)) > 1, f"no label over panel {k}"
    caption = out[top + h:]
    assert len(np.unique(caption.reshape(-1, 3), axis=0)) > 1
    labels = out[:top]
    assert not np.array_equal(labels[:, :w], labels[:, w + PAD:2 * w + PAD])  # "real" is not "imagined"
    assert not np.array_equal(caption, gif_frame(real, imagined, goal, step=3, cost=0.75)[top + h:])
    assert not np.array_equal(caption, gif_frame(real, imagined, goal, step=4, cost=0.25)[top + h:])
    np.testing.assert_array_equal(labels, gif_frame(*frames(1), step=9, cost=9.0)[:top])  # labels never change


def test_a_text_goal_is_written_in_its_panel_and_a_goal_of_another_size_is_fitted():
    real, imagined, _ = frames()
    sofa = panel(gif_frame(real, imagined, "go to the red sofa", step=1, cost=0.0), 2)
    bed = panel(gif_frame(real, imagined, "go to the blue bed near the door", step=1, cost=0.0), 2)
    assert len(np.unique(sofa.reshape(-1, 3), axis=0)) > 1 and not np.array_equal(sofa, bed)
    big = np.zeros((2 * H, 2 * W, 3), np.uint8)
    big[:H] = 255
    fitted = panel(gif_frame(real, imagined, big, step=1, cost=0.0), 2)
    assert fitted.shape == (H * SCALE, W * SCALE, 3) and fitted[0, 0, 0] == 255 and fitted[-1, 0, 0] == 0


def test_frames_of_an_episode_make_one_gif(tmp_path):
    shots = [gif_frame(*frames(s), step=s, cost=0.1 * s) for s in range(3)]
    Image.fromarray(shots[0]).save(tmp_path / "e.gif", save_all=True,
                                   append_images=[Image.fromarray(f) for f in shots[1:]], duration=400, loop=0)
    with Image.open(tmp_path / "e.gif") as gif:
        assert gif.n_frames == 3 and gif.size == (shots[0].shape[1], shots[0].shape[0])


def test_bad_frames_are_refused_by_name():
    real, imagined, goal = frames()
    with pytest.raises(ValueError, match=r"the real frame \(16, 20, 3\) and the imagined frame \(8, 8, 3\) differ"):
        gif_frame(real, imagined[:8, :8], goal, step=0, cost=0.0)
    with pytest.raises(ValueError, match="the goal frame must be .H, W, 3. uint8"):
        gif_frame(real, imagined, goal.astype(np.float32), step=0, cost=0.0)
    with pytest.raises(ValueError, match="scale must be at least 1"):
        gif_frame(real, imagined, goal, step=0, cost=0.0, scale=0)


def test_goal_for_gif_shows_each_task_s_goal():
    view = np.full((H, W, 3), 7, np.uint8)
    env = SimpleNamespace(render_at=lambda pose: SimpleNamespace(rgb=view if list(pose) == [1.0, 2.0, 0.5] else None))
    image = SimpleNamespace(task="image", goal_pose=[1.0, 2.0, 0.5])
    assert goal_for_gif(image, env) is view
    language = SimpleNamespace(task="language", instruction="go to the red sofa")
    assert goal_for_gif(language, env) == "go to the red sofa"
    point = SimpleNamespace(task="point", goal_point=[2.5, -0.25])
    assert goal_for_gif(point, env) == "point goal: 2.50 m ahead, -0.25 m left of the start"
