"""The shortcut objective: targets by hand, grids, bootstrap share, sampler, and a 2-D ring of Gaussians."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from navwm_cli.errors import NavwmError
from navwm_cli.objectives import (
    FlowMatchingObjective,
    ObjectiveError,
    ShortcutConfig,
    ShortcutObjective,
    check_steps,
    sample,
)


class Linear:
    """A toy model out = a * x + b * t + c * d (+ cond["shift"]), recording its calls."""

    def __init__(self, a: float = 0.7, b: float = -0.3, c: float = 0.5) -> None:
        self.a, self.b, self.c = a, b, c
        self.calls: list[dict] = []

    def __call__(self, x, t, d, shift=None):
        self.calls.append({"B": x.shape[0], "t": t.clone(), "d": d.clone(), "shift": shift})
        out = self.a * x + self.b * t[:, None] + self.c * d[:, None]
        return out if shift is None else out + shift


def _hand_target(f, x0, x1, t, d, clip, to_v):
    """The bootstrap target of one sample, step by step with Python floats."""
    xt = [(1 - t) * a + t * b for a, b in zip(x0, x1, strict=True)]
    h = d / 2
    v1 = to_v([f(x, t, h) for x in xt], xt, t)
    xm = [min(max(x + h * v, -clip), clip) for x, v in zip(xt, v1, strict=True)]
    v2 = to_v([f(x, t + h, h) for x in xm], xm, t + h)
    return [min(max((p + q) / 2, -clip), clip) for p, q in zip(v1, v2, strict=True)]


@pytest.mark.parametrize("parameterization", ["velocity", "data"])
@pytest.mark.parametrize("clip", [4.0, 0.6])
def test_bootstrap_target_matches_hand_computation(parameterization, clip):
    cfg = ShortcutConfig(bootstrap_fraction=0.5, teacher="ema", clip=clip, parameterization=parameterization, eps=0.05)
    obj = ShortcutObjective(cfg)
    model = Linear()
    x1 = torch.randn(16, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 2
    out = obj.targets(x1, teacher=model, generator=torch.Generator().manual_seed(2))

    def f(x, t, d):
        return model.a * x + model.b * t + model.c * d

    def to_v(o, x, t):
        if parameterization == "velocity":
            return o
        return [(a - b) / max(1 - t, cfg.eps) for a, b in zip(o, x, strict=True)]

    clipped = False
    for i in range(8):
        x0, t, d = out["x0"][i].tolist(), float(out["t"][i]), float(out["d"][i])
        want = _hand_target(f, x0, x1[i].tolist(), t, d, clip, to_v)
        clipped |= any(abs(w) == clip for w in want)
        assert out["v_target"][i].tolist() == pytest.approx(want, abs=1e-10)
    # the flow-matching rows keep x1 - x0
    torch.testing.assert_close(out["v_target"][8:], x1[8:] - out["x0"][8:])
    assert clipped == (clip < 1), "the small clip should bite, the official 4 should not here"


def test_exact_teacher_gives_its_own_velocity():
    """For one data point the exact field (x1 - x_t) / (1 - t) is its own shortcut for every d."""
    point = torch.tensor([[0.3, -1.2]], dtype=torch.float64)
    cfg = ShortcutConfig(bootstrap_fraction=1.0, teacher="ema", clip=None, parameterization="data", eps=1e-6)
    x1 = point.expand(64, 2).clone()

    def exact(x, t, d):
        return point.expand_as(x)  # data prediction: always the point

    out = ShortcutObjective(cfg).targets(x1, teacher=exact, generator=torch.Generator().manual_seed(0))
    want = (x1 - out["x_t"]) / (1 - out["t"])[:, None]
    torch.testing.assert_close(out["v_target"], want)
    torch.testing.assert_close(out["v_target"], x1 - out["x0"])  # the straight-line velocity


def test_d_grid_and_t_grid():
    cfg = ShortcutConfig(bootstrap_fraction=0.5, teacher="ema", d_min=1 / 128)
    obj = ShortcutObjective(cfg)
    x1 = torch.zeros(1024, 2)
    out = obj.targets(x1, teacher=lambda x, t, d: torch.zeros_like(x), generator=torch.Generator().manual_seed(0))
    boot, d, t = out["bootstrap"], out["d"], out["t"]
    assert int(boot.sum()) == 512 and bool(boot[:512].all())
    db, tb = d[boot], t[boot]
    levels = torch.round(-torch.log2(db)).long()
    torch.testing.assert_close(db, 2.0 ** -levels.double().float())
    counts = torch.bincount(levels, minlength=7)
    assert levels.min() == 0 and levels.max() == 6  # d = 1 .. 1/64; the teacher then sees d/2 down to 1/128
    assert counts.max() - counts.min() <= 1, f"levels not stratified: {counts.tolist()}"
    steps_on_grid = tb / db
    torch.testing.assert_close(steps_on_grid, torch.round(steps_on_grid))
    assert bool((tb >= 0).all()) and bool((tb + db <= 1 + 1e-6).all())
    assert len(torch.unique(tb[levels == 6])) > 16  # t really varies over the fine grids
    # flow-matching rows: d = d_min, t uniform in [0, 1)
    assert bool((d[~boot] == 1 / 128).all())
    tf = t[~boot]
    assert bool((tf >= 0).all()) and bool((tf < 1).all()) and 0.4 < float(tf.mean()) < 0.6
    assert len(torch.unique(tf)) == len(tf)


def test_flow_d_zero_is_the_papers_form():
    obj = ShortcutObjective(ShortcutConfig(bootstrap_fraction=0.0, flow_d=0.0))
    out = obj.targets(torch.zeros(8, 2), generator=torch.Generator().manual_seed(0))
    assert bool((out["d"] == 0).all())


@pytest.mark.parametrize(
    ("fraction", "batch", "expected"), [(0.25, 256, 64), (0.125, 256, 32), (0.25, 10, 2), (0.0, 64, 0), (1.0, 8, 8)]
)
def test_bootstrap_fraction_and_teacher_calls(fraction, batch, expected):
    obj = ShortcutObjective(ShortcutConfig(bootstrap_fraction=fraction, teacher="ema"))
    teacher, student = Linear(), Linear()
    shift = torch.randn(batch, 2)
    loss, logs = obj.loss(
        student, torch.randn(batch, 2), {"shift": shift}, teacher=teacher, generator=torch.Generator().manual_seed(0)
    )
    assert logs["bootstrap_ratio"] == expected / batch
    assert [c["B"] for c in teacher.calls] == ([expected, expected] if expected else [])
    for c in teacher.calls:  # the teacher sees the bootstrap rows' own conditioning
        torch.testing.assert_close(c["shift"], shift[:expected])
    assert [c["B"] for c in student.calls] == [batch]
    assert torch.isfinite(loss)


def test_online_teacher_is_stop_gradient_and_keeps_train_mode():
    torch.manual_seed(0)
    modes = []

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.body = nn.Sequential(nn.Linear(4, 16), nn.Dropout(0.5), nn.Linear(16, 2))

        def forward(self, x, t, d):
            modes.append(self.training)
            return self.body(torch.cat([x, t[:, None], d[:, None]], 1))

    net = model = Net()

    obj = ShortcutObjective(ShortcutConfig(teacher="online", bootstrap_fraction=0.5))
    net.train()
    loss, _ = obj.loss(model, torch.randn(32, 2), generator=torch.Generator().manual_seed(0))
    assert modes == [False, False, True]  # two teacher half steps in eval mode, then the student
    assert net.training
    loss.backward()
    assert all(p.grad is not None for p in net.parameters())
    with pytest.raises(ObjectiveError, match="online"):
        obj.loss(model, torch.randn(32, 2), teacher=model)


def test_ema_teacher_required():
    obj = ShortcutObjective(ShortcutConfig(teacher="ema"))
    with pytest.raises(ObjectiveError, match="teacher"):
        obj.loss(Linear(), torch.randn(8, 2))


def test_flow_matching_equals_zero_bootstrap_and_needs_no_teacher():
    x1 = torch.randn(32, 3)
    a, _ = FlowMatchingObjective(ShortcutConfig(bootstrap_fraction=0.25)).loss(
        Linear(), x1, generator=torch.Generator().manual_seed(3)
    )
    b, _ = ShortcutObjective(ShortcutConfig(bootstrap_fraction=0.0)).loss(
        Linear(), x1, generator=torch.Generator().manual_seed(3)
    )
    assert float(a) == float(b)


def test_loss_space_data_is_velocity_loss_weighted():
    x1 = torch.randn(64, 2, dtype=torch.float64)
    common = {"bootstrap_fraction": 0.25, "teacher": "ema", "eps": 0.05}
    model = Linear()
    obj_v = ShortcutObjective(ShortcutConfig(**common, loss_space="velocity"))
    obj_x = ShortcutObjective(ShortcutConfig(**common, loss_space="data"))
    batch = obj_v.targets(x1, teacher=model, generator=torch.Generator().manual_seed(5))
    err = (model(batch["x_t"], batch["t"], batch["d"]) - batch["v_target"]).pow(2).mean(1)
    w = (1 - batch["t"]).clamp_min(0.05) ** 2
    lv, _ = obj_v.loss(model, x1, teacher=model, generator=torch.Generator().manual_seed(5))
    lx, _ = obj_x.loss(model, x1, teacher=model, generator=torch.Generator().manual_seed(5))
    assert float(lv) == pytest.approx(float(err.mean()))
    assert float(lx) == pytest.approx(float((w * err).mean()))


def test_deterministic_with_a_generator():
    obj = ShortcutObjective(ShortcutConfig(teacher="ema"))
    x1 = torch.randn(32, 2)
    runs = [obj.loss(Linear(), x1, teacher=Linear(), generator=torch.Generator().manual_seed(s))[0] for s in (7, 7, 8)]
    assert float(runs[0]) == float(runs[1]) != float(runs[2])
    s = [sample(Linear(), (16, 2), steps=4, generator=torch.Generator().manual_seed(q)) for q in (1, 1, 2)]
    assert torch.equal(s[0], s[1]) and not torch.equal(s[0], s[2])


@pytest.mark.parametrize("steps", [0, 3, 6, 256, -2, 2.0, True, "4"])
def test_sampler_rejects_bad_step_counts(steps):
    with pytest.raises(ObjectiveError, match=f"got {steps!r}".replace("(", r"\(").replace(")", r"\)")):
        sample(Linear(), (2, 2), steps=steps)
    assert issubclass(ObjectiveError, NavwmError)


def test_sampler_tells_the_model_t_and_d():
    model = Linear()
    x0 = torch.randn(3, 2)
    sample(model, (3, 2), steps=4, x0=x0)
    assert [c["t"].tolist() for c in model.calls] == [[i / 4] * 3 for i in range(4)]
    assert all(c["d"].tolist() == [0.25] * 3 for c in model.calls)
    assert [check_steps(2**k) for k in range(8)] == [1, 2, 4, 8, 16, 32, 64, 128]

    # one step of a constant field lands at x0 + v; "data" lands on its estimate in one step
    torch.testing.assert_close(sample(lambda x, t, d: torch.ones_like(x), (3, 2), steps=1, x0=x0), x0 + 1)
    target = torch.tensor([2.0, -1.0])
    got = sample(lambda x, t, d: target.expand_as(x), (3, 2), steps=1, x0=x0, parameterization="data")
    torch.testing.assert_close(got, target.expand(3, 2))
    with pytest.raises(ObjectiveError, match="x0 has shape"):
        sample(model, (4, 2), x0=x0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("bootstrap_fraction", 1.5),
        ("d_min", 0.3),
        ("d_min", 1.0),
        ("teacher", "frozen"),
        ("parameterization", "eps"),
        ("clip", 0.0),
        ("loss_space", "x"),
    ],
)
def test_config_validation_names_the_value(field, value):
    with pytest.raises(ObjectiveError, match=field):
        ShortcutConfig(**{field: value})


# ---- a 2-D ring of 8 Gaussians: one-step samples ---------------------------------------------

RADIUS, STD = 1.5, 0.08
MODES = RADIUS * torch.stack([torch.tensor([math.cos(a), math.sin(a)]) for a in torch.arange(8) * (math.pi / 4)])


def ring(n: int, g: torch.Generator) -> torch.Tensor:
    return MODES[torch.randint(0, 8, (n,), generator=g)] + STD * torch.randn(n, 2, generator=g)


class RingMLP(nn.Module):
    """x, Fourier features of t and of the level -log2(d) -> 2 outputs."""

    def __init__(self, hidden: int = 128, nfreq: int = 8) -> None:
        super().__init__()
        self.register_buffer("freqs", 2.0 ** torch.arange(nfreq) * math.pi / 2)
        self.net = nn.Sequential(
            nn.Linear(2 + 4 * nfreq, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(),
            nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, 2),
        )  # fmt: skip

    def fourier(self, s: torch.Tensor) -> torch.Tensor:
        a = s[:, None] * self.freqs[None]  # (B, F)
        return torch.cat([a.sin(), a.cos()], 1)  # (B, 2F)

    def forward(self, x: torch.Tensor, t: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        level = -torch.log2(d.clamp_min(1 / 256)) / 8  # (B,) in [0, 1]
        return self.net(torch.cat([x, self.fourier(t), self.fourier(level)], 1))


def train_ring(objective: ShortcutObjective, seed: int, steps: int = 1500, batch: int = 256) -> RingMLP:
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    model = RingMLP()
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    for _ in range(steps):
        loss, _ = objective.loss(model, ring(batch, g), generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model


def one_step_mode_distance(model: RingMLP, seed: int, parameterization: str = "velocity") -> float:
    """Mean distance of 2000 one-step samples to their nearest mode (data itself: about 0.1)."""
    x = sample(
        model,
        (2000, 2),
        steps=1,
        generator=torch.Generator().manual_seed(1000 + seed),
        parameterization=parameterization,
    )
    return float(torch.cdist(x, MODES).min(1).values.mean())


@pytest.fixture
def one_thread():
    """A tiny MLP trains fastest on one thread, and the machine is shared."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_ring_shortcut_beats_flow_matching_in_one_step(one_thread):
    # Measured over seeds 0-4 at 1500 steps: shortcut 0.31-0.33, flow matching 1.03-1.32
    # (flow matching's one step lands on the blurred mean, near the centre of the ring).
    seed = 0
    shortcut = train_ring(ShortcutObjective(ShortcutConfig(teacher="online", bootstrap_fraction=0.25)), seed)
    flow = train_ring(FlowMatchingObjective(), seed)
    d_short, d_flow = one_step_mode_distance(shortcut, seed), one_step_mode_distance(flow, seed)
    assert d_short < 0.45, f"shortcut one-step samples are {d_short:.3f} from the modes"
    assert d_flow > 0.8, f"flow-matching one-step samples are {d_flow:.3f} from the modes"
    assert d_flow > 2.5 * d_short


def test_ring_data_parameterization_with_bootstrap(one_thread):
    # Measured over seeds 0-2: shortcut (data, loss in data space) 0.375-0.389, flow matching 1.38-1.40.
    seed = 1
    cfg = ShortcutConfig(teacher="online", parameterization="data", loss_space="data")
    shortcut = train_ring(ShortcutObjective(cfg), seed)
    flow = train_ring(FlowMatchingObjective(cfg), seed)
    d_short, d_flow = one_step_mode_distance(shortcut, seed, "data"), one_step_mode_distance(flow, seed, "data")
    assert d_short < 0.55, f"data-parameterised shortcut one-step samples are {d_short:.3f} from the modes"
    assert d_flow > 2.5 * d_short
