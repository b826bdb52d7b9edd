"""The control beside the text-image encoder's retrieval table: the named colour alone.

    python benchmarks/retrieval_control.py                      # test apartments 40-49, shipped world model
    python benchmarks/retrieval_control.py --scenes 5,6 --threshold 0.4

Same goal views and instructions as `navwm language evaluate` (`evaluation/language.py`), but the
"encoder" reads no class, room or layout: a frame's score for an instruction is the share of its
pixels whose nearest palette colour (`sim.scene.PALETTE`, within `--threshold` in RGB [0, 1]) is
the colour the instruction names. It shows how much of the encoder's top-1 a colour detector
alone would get, on rendered and on imagined views.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from navwm_cli.data.collect import parse_scenes
from navwm_cli.evaluation.language import goal_views, retrieval_table
from navwm_cli.planning.models import load_world_model
from navwm_cli.sim.scene import PALETTE


class ColourControl:
    """Stands in for the encoder: a frame's vector is its share of pixels near each palette colour,
    a sentence's the palette colours it names."""

    def __init__(self, threshold: float) -> None:
        self.names, self.threshold = list(PALETTE), float(threshold)
        self.palette = np.array([PALETTE[c] for c in self.names])  # (P, 3)

    def images(self, frames: np.ndarray) -> np.ndarray:
        rgb = np.asarray(frames, dtype=np.float64) / 255.0  # (K, H, W, 3)
        d = np.linalg.norm(rgb[..., None, :] - self.palette, axis=-1)  # (K, H, W, P)
        near = (d == d.min(-1, keepdims=True)) & (d < self.threshold)
        return near.mean(axis=(1, 2))  # (K, P)

    def texts(self, sentences: list[str]) -> np.ndarray:
        return np.array([[float(c in s.split()) for c in self.names] for s in sentences])  # (A, P)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default="40-49")
    ap.add_argument("--world-model", default="shipped")
    ap.add_argument("--threshold", type=float, default=0.4)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    model = load_world_model(args.world_model) if args.world_model else None
    views = [goal_views(s, model, seed=args.seed) for s in parse_scenes(args.scenes)]
    table = retrieval_table(ColourControl(args.threshold), views, args.seed)
    print(f"colour control, {table['objects']} objects, chance {table['chance']:.2f}")
    print("| views | all | held-out pairs | paraphrases |\n|---|---|---|---|")
    for source, row in table["sources"].items():
        cells = [f"{row[k]['top1']:.2f} ({row[k]['right']}/{row[k]['asked']})" for k in ("all", "held_out_pairs", "paraphrase")]
        print(f"| {source} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
