"""Named, versioned benchmark protocols: the one way navwm reports closed-loop results.

A protocol fixes everything an episode's outcome depends on except the method: the validation and
test apartments (disjoint from each other and from every apartment a shipped model trained on),
the tasks, the tiers (distance range, what makes a route hard, step budget), the episodes per
scene, task and tier, the episode seed, and the planner (CEM, MPC, scorers, posterior means).
Settings are tuned on ``validation``; tables are computed on ``test``. A change to any of these is
a new version (``apartments-v2``), never an edit of ``apartments-v1``: records say which protocol
and split they ran, and the report refuses to mix them.

``apartments-v1`` (docs/decisions.md, "The benchmark protocol"):

- **training** (never evaluated on): apartments 10-29, the data of every shipped model
  (``navwm_cli/assets/*/README.md``: ``navwm collect --scenes 10-29``); also apartment-7, on which the
  first world models were trained and which ``navwm demo`` fine-tunes on, and apartments 101-105,
  kept out of every split for fine-tuning ablations.
- **validation**: apartments 0-6, 8 and 9. None was trained on, but all were looked at: the 16 x 2
  search and the weight-free image recipe were chosen on 0-4, the shipped checkpoint on 5-6, and the
  iCEM trial ran on 5, 6, 8 and 9. That is what a validation split is for.
- **test**: apartments 40-49, which no training, tuning or published figure has used (30-39 are left
  out as a margin: nothing records whether exploratory runs looked at them).
- tasks image, point and language (the weight-free text recipe: the shipped text-image encoder,
  chosen on validation apartments 5, 6, 8, 9); tiers ``easy`` (1-4 m, 60
  steps) and ``hard`` (:mod:`navwm_cli.sim.tiers`: 4-8 m, another
  room through a doorway, the straight line blocked, an obstacle on the route hidden from the start;
  160 steps); 3 episodes per scene, task and tier on validation (27 per cell), 5 on test (50);
  CEM 16 x 2 with 4 elites and anchor initialisation, 4 commands per plan step, the weight-free
  image recipe with the clearance of the imagined depth
  (``latent-l2:pool=8 + 0.4*clearance + 0.05*revisit + avoid-seen``), the text recipe, the ``point``
  scorer, posterior means, one shortcut step. These were the planner's defaults when the protocol
  was defined (the `planning` section of :mod:`navwm_cli.config`); its scorers are written out here,
  so a later default changes no protocol: since 2026-12-24 the default image recipe reads
  ``clearance:depth=map`` and ends in ``0.1*follow``, an ``apartments-v1`` row with its own
  ``image-scorer`` (docs/results.md, "Speed" and "The goal network leads"). A test pins them.

A protocol fixes the planner of its rows, not their model: ``wm=shipped`` plans with whatever
``shipped`` names (``shipped:NAME`` names one model for good). An ablation adds a row that changes one
setting and says so in its name and records: ``--method wm-random=shipped,init=random`` plans with
random CEM initialisation beside ``--method wm=shipped`` on the same episodes (every record has its
``init`` and ``scorer``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from navwm_cli.errors import ConfigError
from navwm_cli.evaluation.navigation import Method, NavigationEval, TierSettings
from navwm_cli.planning.cem import CEMConfig
from navwm_cli.planning.defaults import PLANNER, cem_config
from navwm_cli.planning.mpc import MPCConfig
from navwm_cli.sim.robot import RobotConfig

SPLITS = ("validation", "test")


def _apartments(*numbers: int) -> tuple[str, ...]:
    return tuple(f"apartment-{k}" for k in numbers)


@dataclass(frozen=True)
class Protocol:
    """One versioned benchmark definition (see the module doc for ``apartments-v1``)."""

    name: str  # e.g. "apartments-v1"
    validation: tuple[str, ...]  # scenes settings may be tuned on
    test: tuple[str, ...]  # scenes tables are computed on
    excluded: tuple[str, ...]  # scenes some model trained or fine-tuned on: never evaluated on
    tasks: tuple[str, ...]
    tiers: tuple[TierSettings, ...]
    episodes: dict[str, int]  # per scene, task and tier, by split
    seed: int  # the episode lists' seed
    cem: CEMConfig
    execute_steps: int  # commands driven per plan step
    scorers: dict[str, str] = field(default_factory=dict)  # task -> scorer spec
    wm_mean: bool = PLANNER.wm_mean  # world models plan on their posterior means
    wm_steps: int = 1
    topomap_distance: float = 2.5
    topomap_every: int = 4
    image_size: int | str = RobotConfig.image_size

    def scenes(self, split: str) -> tuple[str, ...]:
        if split not in SPLITS:
            raise ConfigError(f"--split {split!r}: expected {' or '.join(SPLITS)}")
        return self.validation if split == "validation" else self.test

    def tier(self, name: str) -> TierSettings:
        for t in self.tiers:
            if t.name == name:
                return t
        raise ConfigError(f"--tier {name!r}: {self.name} has {', '.join(t.name for t in self.tiers)}")

    def evaluation(self, split: str, methods: list[Method], tasks: list[str] | None = None,
                   tiers: list[str] | None = None, scenes: list[str] | None = None, episodes: int | None = None,
                   gifs: int = 0) -> NavigationEval:
        """The evaluation of ``methods`` on ``split``, or on a slice of it: some of its tasks, tiers
        and scenes, and the first ``episodes`` of each list (the lists are prefix-stable). On the
        validation split ``episodes`` may also exceed the protocol's count: the first ones are the
        protocol's episodes, the rest more of the same draw, for a choice that its few episodes
        cannot separate. The test split keeps its count (a new protocol version adds test episodes)."""
        all_scenes = self.scenes(split)
        bad = [t for t in tasks or [] if t not in self.tasks]
        if bad:
            raise ConfigError(f"--task {', '.join(bad)}: {self.name} has {', '.join(self.tasks)}")
        bad = [s for s in scenes or [] if s not in all_scenes]
        if bad:
            raise ConfigError(f"--scenes {', '.join(bad)}: not in {self.name}'s {split} split "
                              f"({', '.join(all_scenes)})")
        n = self.episodes[split]
        if episodes is not None and not (1 <= episodes <= n or (split == "validation" and episodes >= 1)):
            allowed = f"at least 1 (the first {n} are the protocol's)" if split == "validation" else \
                f"1 to {n}, its count per scene, task and tier on {split}"
            raise ConfigError(f"--episodes {episodes}: {self.name} takes {allowed}")
        return NavigationEval(
            methods=methods, tasks=list(tasks or self.tasks), scenes=list(scenes or all_scenes),
            episodes=episodes or n, seed=self.seed, init=self.cem.init, scorers=dict(self.scorers),
            cem=CEMConfig(**{k: getattr(self.cem, k) for k in CEMConfig.__dataclass_fields__}),
            mpc=MPCConfig(execute_steps=self.execute_steps, max_steps=max(t.max_steps for t in self.tiers)),
            tiers=[self.tier(t) for t in dict.fromkeys(tiers or [t.name for t in self.tiers])],
            topomap_distance=self.topomap_distance, topomap_every=self.topomap_every, image_size=self.image_size,
            wm_steps=self.wm_steps, wm_mean=self.wm_mean, gifs=gifs, protocol=self.name, split=split)


APARTMENTS_V1 = Protocol(
    name="apartments-v1",
    validation=_apartments(0, 1, 2, 3, 4, 5, 6, 8, 9),
    test=_apartments(*range(40, 50)),
    excluded=_apartments(*range(10, 30), 7, *range(101, 106)),
    tasks=("image", "point", "language"),
    tiers=(TierSettings("easy", 1.0, 4.0, 60), TierSettings("hard", 4.0, 8.0, 160)),
    episodes={"validation": 3, "test": 5},
    seed=0,
    cem=cem_config(PLANNER, init="anchor"),  # 16 x 2, 4 elites (the planning section of navwm_cli/config.py; pinned by a test)
    execute_steps=PLANNER.execute_steps,
    scorers={"image": "latent-l2:pool=8 + 0.4*clearance + 0.05*revisit + avoid-seen", "point": "point",
             "language": "textimage:frames=min + 0.4*clearance + 0.05*revisit + avoid-seen"},
    wm_mean=PLANNER.wm_mean,
)

PROTOCOLS: dict[str, Protocol] = {p.name: p for p in (APARTMENTS_V1,)}


def get_protocol(name: str) -> Protocol:
    """The protocol called ``name``; a ConfigError lists the known ones."""
    if name not in PROTOCOLS:
        raise ConfigError(f"--protocol {name!r}: expected one of {', '.join(PROTOCOLS)}")
    return PROTOCOLS[name]


__all__ = ["APARTMENTS_V1", "PROTOCOLS", "SPLITS", "Protocol", "get_protocol"]
