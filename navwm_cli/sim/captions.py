"""What a camera frame shows, in words the simulator can state truthfully (for language goals).

The segmentation pass (:meth:`~navwm_cli.sim.env.NavEnv.render_labels_at`) says which piece of
furniture each pixel shows; with the depth frame that gives, per object in view, the share of the
frame it covers and its distance (:func:`view_objects`). A :class:`Query` is a description (colour,
class, room, near or not) and :meth:`Query.holds` checks it against a view, so a frame and a
sentence match exactly when the simulator says the sentence is true of the frame: the contrastive
targets of the text-image encoder (``training/textimage.py``) and the truth of its retrieval tests.

Sentences come from templates. ``TRAIN_TEMPLATES`` are what the encoder learns from; the
instructions of language episodes (``sim/tasks.py``'s ``INSTRUCTIONS``) are among them, since
they are what the planner asks. ``PARAPHRASE_TEMPLATES`` are never trained on (with words the
training sentences do not use): they measure whether the encoder understands more than its
templates. ``HELD_OUT_PAIRS`` are (colour, class) pairs that no training sentence names
together; frames showing them are still trained on, described by other words.
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from navwm_cli.errors import SimError
from navwm_cli.sim.robot import RobotConfig
from navwm_cli.sim.scene import FURNITURE, PALETTE, ROOM_ORDER, ApartmentSpec
from navwm_cli.sim.tasks import INSTRUCTIONS

#: Nearer than this (median depth of its pixels, metres) an object is "near": within reach of a
#: language goal's 1 m success radius once the robot drives up to it.
NEAR_M = 1.5
#: An object covering less of the frame than this is not "in view" for a description.
MIN_SHARE = 0.02
#: An instruction's goal: the object near and covering at least this share of the frame.
GOAL_SHARE = 0.12

#: (colour, class) pairs no training sentence names together (retrieval measures generalisation).
HELD_OUT_PAIRS = frozenset({("red", "sofa"), ("blue", "cabinet"), ("green", "chair"), ("yellow", "lamp"),
                            ("white", "table"), ("black", "shelf"), ("orange", "plant"), ("purple", "bed")})


@dataclass(frozen=True)
class ViewObject:
    """One piece of furniture in a frame."""

    index: int  # into spec.objects
    colour: str
    cls: str
    room: str
    share: float  # of the frame's pixels
    distance: float  # median depth of its pixels, metres

    @property
    def near(self) -> bool:
        return self.distance < NEAR_M


def view_objects(spec: ApartmentSpec, labels: np.ndarray, depth: np.ndarray) -> list[ViewObject]:
    """The furniture a frame shows (``labels`` from ``render_labels_at``, ``depth`` metres), largest first."""
    labels, depth = np.asarray(labels), np.asarray(depth)
    out = []
    for index in np.unique(labels):
        if index < 0:
            continue
        mask = labels == index
        obj = spec.objects[int(index)]
        out.append(ViewObject(int(index), obj.colour, obj.cls, obj.room, float(mask.mean()),
                              float(np.median(depth[mask]))))
    return sorted(out, key=lambda v: -v.share)


@dataclass(frozen=True)
class Query:
    """A description of a frame: any of colour, class, room, and near (True), far (False) or either (None)."""

    colour: str | None = None
    cls: str | None = None
    room: str | None = None
    near: bool | None = None
    min_share: float = MIN_SHARE

    def matches(self, v: ViewObject) -> bool:
        return ((self.colour is None or v.colour == self.colour) and (self.cls is None or v.cls == self.cls)
                and (self.room is None or v.room == self.room) and v.share >= self.min_share
                and (self.near is None or v.near == self.near))

    def holds(self, view: list[ViewObject]) -> bool:
        """True when some object in the view fits the description."""
        return any(self.matches(v) for v in view)

    def pair(self) -> tuple[str, str] | None:
        return (self.colour, self.cls) if self.colour and self.cls else None


# Templates: {name} is "colour class" (or the class alone, or the colour + "thing"), {room} the room.
# Instructions: the goal is the object near and large in view; the episodes' own first.
GOAL_TEMPLATES = (*INSTRUCTIONS, "go to the {name}", "drive up to the {name}", "stop next to the {name}")
NEAR_TEMPLATES = ("a {name} close by", "right in front of the {name}", "the {name} up close",
                  "the {name} nearby in the {room}")
FAR_TEMPLATES = ("a {name} in the distance", "the {name} far away", "the {name} across the {room}")
ANY_TEMPLATES = ("a {name}", "the {name} in the {room}", "there is a {name}", "a view of the {name}")
TRAIN_TEMPLATES = GOAL_TEMPLATES + NEAR_TEMPLATES + FAR_TEMPLATES + ANY_TEMPLATES
#: Never trained on: instructions in other words (retrieval's paraphrase test).
PARAPHRASE_TEMPLATES = ("please move towards the {name}", "i want to reach the {name} in the {room}",
                        "approach the {name}", "could you bring me to the {name}",
                        "your target is the {name} of the {room}")

VOCABULARY = tuple(sorted({w for t in TRAIN_TEMPLATES for w in t.replace(".", " ").split() if "{" not in w}
                          | {w for c in FURNITURE for w in c.split()} | set(PALETTE) | {"thing"}
                          | {w for r in ROOM_ORDER for w in r.split()}))


def goal_query(colour: str, cls: str, room: str | None = None) -> Query:
    """What an instruction to go to the ``colour cls`` asks of the final view."""
    return Query(colour, cls, room, near=True, min_share=GOAL_SHARE)


def describe(view: list[ViewObject], rng: np.random.Generator, held_out: frozenset = HELD_OUT_PAIRS,
             templates: tuple[str, ...] = TRAIN_TEMPLATES) -> tuple[str, Query] | None:
    """A true sentence about the frame and the query it states, or None when no furniture is in view.

    The object described is drawn in proportion to its share of the frame; the template decides
    near / far / either (a goal or near template only for a near object, a far one only for a far
    one); the name is its colour and class, or one of them alone, never a held-out pair together.
    """
    view = [v for v in view if v.share >= MIN_SHARE]
    if not view:
        return None
    shares = np.array([v.share for v in view])
    v = view[int(rng.choice(len(view), p=shares / shares.sum()))]
    fits = [t for t in templates
            if (t in GOAL_TEMPLATES and v.near and v.share >= GOAL_SHARE) or (t in NEAR_TEMPLATES and v.near)
            or (t in FAR_TEMPLATES and not v.near) or t in ANY_TEMPLATES or t not in TRAIN_TEMPLATES]
    template = fits[int(rng.integers(len(fits)))]
    naming = ["both", "class", "colour"] if (v.colour, v.cls) not in held_out else ["class", "colour"]
    how = naming[int(rng.choice(len(naming), p=[0.7, 0.2, 0.1] if len(naming) == 3 else [0.7, 0.3]))]
    colour, cls = (v.colour if how != "class" else None), (v.cls if how != "colour" else None)
    name = f"{colour} {cls}" if colour and cls else (cls or f"{colour} thing")
    room = v.room if "{room}" in template else None
    near = True if template in GOAL_TEMPLATES + NEAR_TEMPLATES else False if template in FAR_TEMPLATES else None
    share = GOAL_SHARE if template in GOAL_TEMPLATES else MIN_SHARE
    return template.format(name=name, room=v.room), Query(colour, cls, room, near, share)


def instruction(template: str, colour: str, cls: str, room: str) -> str:
    return template.format(name=f"{colour} {cls}", room=room)


def tokens(text: str) -> list[str]:
    """Lower-case words, punctuation dropped (the text tower's input)."""
    return "".join(c if c.isalnum() or c == " " else " " for c in text.lower()).split()


# Views: frames and what each shows, collected from the embedded apartments.


@dataclass
class Views:
    """Frames and what each shows."""

    rgb: np.ndarray  # (N, H, W, 3) uint8
    objects: list[list[ViewObject]]  # per frame, largest first
    scene: list[str]
    source: list[str]  # render | mean | sample
    pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3) where the true view was taken

    def __len__(self) -> int:
        return len(self.rgb)

    def save(self, path: Path) -> None:
        tmp = path.with_suffix(".tmp.npz")
        objects = json.dumps([[v.__dict__ for v in frame] for frame in self.objects])
        np.savez_compressed(tmp, rgb=self.rgb, objects=np.array(objects), scene=np.array(self.scene),
                            source=np.array(self.source), pose=self.pose)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> Views:
        with np.load(path) as z:
            objects = [[ViewObject(**v) for v in frame] for frame in json.loads(str(z["objects"]))]
            return cls(z["rgb"], objects, [str(s) for s in z["scene"]], [str(s) for s in z["source"]], z["pose"])

    @classmethod
    def concat(cls, parts: list[Views]) -> Views:
        parts = [p for p in parts if len(p)]
        if not parts:
            raise SimError("no views were collected")
        return cls(np.concatenate([p.rgb for p in parts]), [o for p in parts for o in p.objects],
                   [s for p in parts for s in p.scene], [s for p in parts for s in p.source],
                   np.concatenate([p.pose for p in parts]))


def facing_pose(env: Any, rng: np.random.Generator, near: tuple[float, float] = (0.4, 2.5)) -> np.ndarray | None:
    """A free pose looking at a random piece of furniture from ``near`` metres (yaw jittered)."""
    obj = env.spec.objects[int(rng.integers(len(env.spec.objects)))]
    for _ in range(20):
        angle = rng.uniform(-math.pi, math.pi)
        d = rng.uniform(*near) + max(obj.half_xy)
        xy = np.asarray(obj.center[:2]) + d * np.array([math.cos(angle), math.sin(angle)])
        if env.is_pose_free(xy, margin=0.05):
            yaw = math.atan2(obj.center[1] - xy[1], obj.center[0] - xy[0]) + rng.normal(0, 0.25)
            return np.array([xy[0], xy[1], yaw])
    return None


def _poses(env: Any, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    poses: list[np.ndarray] = []
    while len(poses) < n:
        pose = facing_pose(env, rng) if rng.random() < 0.6 else env.sample_free_pose(rng, clearance=0.25)
        if pose is not None:
            poses.append(np.asarray(pose, dtype=np.float64))
    return poses


def render_views(scene: str, n: int, seed: int, image_size: Any = RobotConfig.image_size) -> Views:
    """``n`` rendered frames of ``scene`` and what each shows."""
    from navwm_cli.sim.env import make_env

    env = make_env(scene, image_size=image_size)
    try:
        rng = np.random.default_rng([seed, zlib.crc32(scene.encode())])
        poses = _poses(env, n, rng)
        rgb, objects = [], []
        for pose in poses:
            obs = env.render_at(pose)
            rgb.append(obs.rgb)
            objects.append(view_objects(env.spec, env.render_labels_at(pose), obs.depth))
        return Views(np.stack(rgb), objects, [scene] * n, ["render"] * n, np.stack(poses))
    finally:
        env.close()
