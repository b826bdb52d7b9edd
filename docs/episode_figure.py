"""The README's picture: one shipped test episode from above, beside what the world model imagined.

Left: the apartment from above with the paths of the world model (``wm``) and its blind control
(``blind``) on one episode of the shipped records, start arrow and goal cross
(:func:`navwm_cli.sim.topdown.render_topdown`). Right: at the episode's first plan step, the camera
frames the robot then really saw along its driven path (top row) and the frames the shipped world
model imagined for the same eleven poses from the first frame alone, in one network pass (bottom
row; posterior mean, as the planner uses it).

    python docs/episode_figure.py                          # writes docs/episode.png
    python docs/episode_figure.py --episode apartment-41-image-0-0003 --out /tmp/e.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from navwm_cli.data.windows import relative_actions
from navwm_cli.evaluation.records import load_records
from navwm_cli.planning.registry import load_model, parse_model
from navwm_cli.sim.env import make_env
from navwm_cli.sim.scene import generate_apartment, parse_scene_name
from navwm_cli.sim.topdown import TRAJECTORY_COLOURS, render_topdown

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "benchmarks" / "results" / "apartments-v1-test-image-easy.jsonl.gz"
SHOWN = (1, 3, 5, 7, 9, 11)  # which of the eleven future frames the strip shows
SCALE = 2  # nearest-neighbour upscaling of each 64 px frame
BACKGROUND, TEXT = (255, 255, 255), (20, 20, 20)


def episode_figure(episode_id: str, methods: tuple[str, ...] = ("wm", "blind"), checkpoint: str = "shipped:unet3d-cpu-apartments") -> Image.Image:
    records = {r["method"]: r for r in load_records(RECORDS) if r["episode_id"] == episode_id}
    if not records:
        raise SystemExit(f"{RECORDS.name}: no episode {episode_id}")
    rs = [records[m] for m in methods]
    spec = generate_apartment(parse_scene_name(rs[0]["scene"]))
    paths = [np.asarray(r["trajectory"]) for r in rs]  # (K, 3) poses, one per step
    colours = [TRAJECTORY_COLOURS[k] for k in range(len(rs))]
    top = Image.fromarray(render_topdown(spec, paths, poses=[paths[0][0]], goals=[rs[0]["goal_pose"]],
                                         colours=colours, px_per_m=48, labels=False))

    poses = paths[0]  # the world model's own driven path
    L = 11
    future = np.minimum(np.arange(1, L + 1), len(poses) - 1)
    env = make_env(rs[0]["scene"])
    first = env.render_at(poses[0])
    real = [env.render_at(poses[j]).rgb for j in future]  # (H, W, 3) each
    env.close()
    model = load_model(parse_model(checkpoint), mean=True)
    actions = relative_actions(poses, 0, future)  # (L, 4)
    imagined = model.imagine(first.rgb[None, None], actions[None], seed=0,
                             context_depth=first.depth[None, None])["rgb"][0]  # (L, H, W, 3)

    goal_env = make_env(rs[0]["scene"])
    goal = goal_env.render_at(rs[0]["goal_pose"]).rgb
    goal_env.close()

    h, w = first.rgb.shape[0] * SCALE, first.rgb.shape[1] * SCALE
    pad, label_w, line = 6, 64, 16
    columns = len(SHOWN) + 2  # the current frame, the shown futures, the goal image
    strip_w = label_w + columns * (w + pad)
    legend = line * len(rs) + 8
    canvas = Image.new("RGB", (top.width + 2 * pad + strip_w, max(top.height + legend, 2 * (h + 2 * line) + line)),
                       BACKGROUND)
    draw = ImageDraw.Draw(canvas)
    canvas.paste(top, (0, 0))
    y = top.height + 4
    for r, c in zip(rs, colours, strict=True):
        draw.rectangle([6, y + 3, 18, y + 9], fill=c)
        draw.text((24, y), f"{r['method']}: {'reached the goal' if r['success'] else 'failed'}, "
                           f"{r['steps']} steps, SPL {r['spl']:.2f}", fill=TEXT)
        y += line
    x0 = top.width + 2 * pad

    def put(frame: np.ndarray, col: int, row: int, label: str) -> None:
        x, y = x0 + label_w + col * (w + pad), row * (h + 2 * line)
        draw.text((x, y + 2), label, fill=TEXT)
        canvas.paste(Image.fromarray(frame).resize((w, h), Image.NEAREST), (x, y + line))

    put(first.rgb, 0, 0, "now (the input)")
    for k, t in enumerate(SHOWN):
        put(real[t - 1], k + 1, 0, f"+{t / 4:.2f} s")
        put(imagined[t - 1], k + 1, 1, f"+{t / 4:.2f} s")
    put(goal, columns - 1, 0, "goal image")
    draw.text((x0, line + h // 2 - 6), "real", fill=TEXT)
    draw.text((x0, h + 3 * line + h // 2 - 6), "imagined", fill=TEXT)
    draw.text((x0 + label_w, h + 3 * line + h // 2 - 6), "one pass,\nfrom \"now\"\nand the\nposes above", fill=TEXT)
    return canvas


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episode", default="apartment-40-image-0-0000")
    p.add_argument("--checkpoint", default="shipped:unet3d-cpu-apartments")  # the model of the `wm` rows
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "episode.png")
    a = p.parse_args()
    episode_figure(a.episode, checkpoint=a.checkpoint).save(a.out, optimize=True)
    print(a.out)


if __name__ == "__main__":
    main()
