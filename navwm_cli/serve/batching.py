"""Micro-batching: the world-model calls of several robots' plans merged into one batched call.

Each plan step calls ``model.imagine`` once per CEM iteration with its N candidates. With several
robots planning at once (``navwm serve --workers K --micro-batch``), :class:`MicroBatcher` holds
the first call for up to ``wait_s`` while the others arrive, runs them as one call of sum(N)
candidates, and hands each caller its rows. The first waiting caller leads: it waits, takes every
call pending by then, and runs the batch (one batch at a time: calls that arrive while a batch
runs form the next one). Each call keeps its own noise (``WorldModel.imagine`` with a list of
``(seed, rows)`` segments), so a robot's imagination does not depend on who it was batched with,
up to the float rounding of a larger batch.

It pays where one big call is cheaper than several small ones: a GPU, or a CPU whose cores a
single small call leaves idle. On a CPU that one call already saturates, it only adds the wait
(``benchmarks/serve_load.py`` measures both; docs/results.md has the table).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class _Call:
    context: np.ndarray
    actions: np.ndarray
    seed: Any
    depth: np.ndarray | None
    done: threading.Event = field(default_factory=threading.Event)
    result: dict[str, Any] | None = None
    error: BaseException | None = None


class MicroBatcher:
    """Wraps a :class:`~navwm_cli.planning.models.WorldModelAdapter`; :meth:`bind` gives a planner-facing model."""

    def __init__(self, model: Any, wait_s: float = 0.01, max_rows: int = 1024) -> None:
        self.model, self.wait_s, self.max_rows = model, float(wait_s), int(max_rows)
        self._lock = threading.Lock()
        self._run_lock = threading.Lock()
        self._pending: list[_Call] = []
        self._leading = False
        self.batches: deque[int] = deque(maxlen=4096)  # calls per batch, the latest runs (for the load test)

    def bind(self) -> BatchedModel:
        return BatchedModel(self)

    def imagine(self, context: np.ndarray, actions: np.ndarray, seed: Any, context_depth: np.ndarray | None) -> dict[str, Any]:
        call = _Call(np.asarray(context), np.asarray(actions), seed, context_depth)
        with self._lock:
            self._pending.append(call)
            lead = not self._leading
            if lead:
                self._leading = True
        if lead:
            self._lead()
        call.done.wait()
        if call.error is not None:
            raise call.error
        assert call.result is not None
        return call.result

    def _lead(self) -> None:
        time.sleep(self.wait_s)
        with self._run_lock:  # one batch at a time; later calls keep joining this one meanwhile
            with self._lock:
                calls, self._pending, self._leading = self._pending, [], False
            groups: dict[tuple[Any, ...], list[_Call]] = {}
            for c in calls:  # calls batch together when their inputs stack
                groups.setdefault((c.context.shape[1:], c.actions.shape[1:], c.depth is None), []).append(c)
            for group in groups.values():
                per_batch = max(1, self.max_rows // max(1, len(group[0].context)))  # calls per world-model call
                for start in range(0, len(group), per_batch):
                    self._run(group[start:start + per_batch])

    def _run(self, calls: list[_Call]) -> None:
        try:
            rows = [len(c.context) for c in calls]
            depth = None if calls[0].depth is None else np.concatenate([c.depth for c in calls])
            out = self.model.imagine(np.concatenate([c.context for c in calls]),
                                     np.concatenate([c.actions for c in calls]), None,
                                     seed=[(int(c.seed), n) for c, n in zip(calls, rows, strict=True)],
                                     **({} if depth is None else {"context_depth": depth}))
            self.batches.append(len(calls))
            offset = 0
            for c, n in zip(calls, rows, strict=True):
                c.result = {k: (v[offset:offset + n] if isinstance(v, np.ndarray) or hasattr(v, "shape") else v)
                            for k, v in out.items()}
                offset += n
        except BaseException as e:  # every caller of the batch gets the error
            for c in calls:
                c.error = e
        finally:
            for c in calls:
                c.done.set()


class BatchedModel:
    """The planner's view of a :class:`MicroBatcher`: the wrapped model's attributes, batched ``imagine``."""

    def __init__(self, batcher: MicroBatcher) -> None:
        self._batcher = batcher
        inner = batcher.model
        self.horizon, self.context_frames, self.image_size = inner.horizon, inner.context_frames, inner.image_size
        self.dt, self.max_v, self.max_w = inner.dt, inner.max_v, inner.max_w
        self.world_model = getattr(inner, "world_model", None)

    def imagine(self, context: np.ndarray, actions: np.ndarray, velocities: np.ndarray | None = None,
                seed: int = 0, context_depth: np.ndarray | None = None) -> dict[str, Any]:
        return self._batcher.imagine(context, actions, seed, context_depth)
