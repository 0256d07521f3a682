"""Episode collection for training on several workers: in this process, or as Ray actors (one per worker).

Workers run the sampling policy with a copy of the learner's weights and return, per episode, what the learner
needs to rebuild the loss: every step's network inputs and sampled action, and the rewards. The learner recomputes
the log-probabilities with its own network (autograd graphs do not travel between processes), so the update is
the same whichever worker ran an episode. Every episode has its own random streams, derived from
(seed, update, episode index) — not from a shared sequential generator — so the result does not depend on how the
episodes were spread: a Ray run equals a local run of the same seed (and of any worker count).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .env import RewardOptions, run_sequence
from .episode import Episode, Truth
from .policy import PolicyNet, PolicySelector, Precision, von_mises_log_prob

SourceFactory = Callable[[], Callable[[np.random.Generator, int], Episode]]
"""() → an episode source; called once in every worker (loading scenes there, not shipping them)"""


@dataclass(frozen=True)
class Job:
    """Episode ``k`` of update ``update`` of a run seeded ``seed``, of a batch of ``batch`` episodes."""

    seed: int
    update: int
    k: int
    batch: int


@dataclass
class Rollout:
    """One episode's sampled trajectory: steps (inputs B, C, u as arrays; azimuth, elevation), rewards per view."""

    steps: list[tuple[tuple[np.ndarray, np.ndarray, np.ndarray], float, float]]
    rewards: list[list[float]]
    completed: list[bool]
    mean_cameras: float
    seconds: float


def rollout(net: PolicyNet, source: Callable[[np.random.Generator, int], Episode], job: Job, precision: Precision,
            budget: int) -> Rollout:
    """Run the sampling policy on one episode with the job's own random streams."""
    t0 = time.perf_counter()
    ep = source(np.random.default_rng([job.seed, job.update, job.k, 0]), job.update * job.batch + job.k)
    if isinstance(ep, Truth) or not isinstance(ep, Episode):
        raise TypeError(f"training takes annotation-free Episode objects only, got {type(ep).__name__}")
    sel = PolicySelector(net, precision, sample=True, rng=np.random.default_rng([job.seed, job.update, job.k, 1]),
                         keep_inputs=True)
    with torch.no_grad():
        res = run_sequence(ep, sel, budget=budget, rewards=RewardOptions())
    return Rollout(sel.steps, [list(map(float, r)) for r in res.rewards], list(res.completed),
                   float(res.mean_cameras), time.perf_counter() - t0)


def log_probs(net: PolicyNet, rollouts: Sequence[Rollout], precision: Precision) -> list[torch.Tensor]:
    """Every step's log π(action | inputs) under ``net``, with gradients."""
    out = []
    for r in rollouts:
        for (B, C, u), a, e in r.steps:
            # copies: arrays that came through Ray's object store are read-only
            mu_a, mu_e = net(torch.tensor(B), torch.tensor(C), torch.tensor(u))
            out.append(von_mises_log_prob(torch.tensor(a), mu_a[0], precision.azimuth)
                       + von_mises_log_prob(torch.tensor(e), mu_e[0], precision.elevation))
    return out


class LocalCollector:
    """The workers' code, in this process, one episode after the other."""

    def __init__(self, factory: SourceFactory) -> None:
        self.source = factory()

    def collect(self, net: PolicyNet, jobs: Sequence[Job], precision: Precision, budget: int) -> list[Rollout]:
        """Roll out every job with ``net`` (its weights as they are now)."""
        return [rollout(net, self.source, j, precision, budget) for j in jobs]

    def close(self) -> None:
        """Nothing to release."""


class RayCollector:
    """``workers`` Ray actors (1 CPU each) on this machine (``address`` None) or on a cluster."""

    def __init__(self, factory: SourceFactory, workers: int, address: str | None = None, only_blob: bool = False
                 ) -> None:
        import ray

        self._started = not ray.is_initialized()
        if self._started:
            import logging

            from ..batch import check_ray_address

            kw: dict[str, Any] = {"log_to_driver": False, "logging_level": logging.ERROR}
            if address:
                check_ray_address(address)  # (ray.init waits on a dead cluster without end)
            ray.init(address=address, **kw) if address else ray.init(num_cpus=workers, include_dashboard=False, **kw)
        actor: Any = ray.remote(num_cpus=1)(_Worker)
        self.actors: list[Any] = [actor.remote(factory, only_blob) for _ in range(workers)]

    def collect(self, net: PolicyNet, jobs: Sequence[Job], precision: Precision, budget: int) -> list[Rollout]:
        """Jobs spread round-robin over the actors; results back in job order."""
        import ray

        weights = ray.put({k: v.detach().clone() for k, v in net.state_dict().items()})
        n = len(self.actors)
        parts = [list(jobs[i::n]) for i in range(n)]
        futures = [a.run.remote(weights, p, precision, budget) for a, p in zip(self.actors, parts, strict=True) if p]
        results = ray.get(futures)
        out: list[Rollout | None] = [None] * len(jobs)
        for i, res in enumerate(results):
            for j, r in enumerate(res):
                out[i + j * n] = r
        return [r for r in out if r is not None]

    def close(self) -> None:
        """Stop the actors (and Ray, when this collector started it)."""
        import ray

        for a in self.actors:
            ray.kill(a)
        if self._started:
            ray.shutdown()


class _Worker:
    """A Ray actor: its own episode source and network copy."""

    def __init__(self, factory: SourceFactory, only_blob: bool) -> None:
        import numba

        torch.set_num_threads(1)  # one CPU per actor: the simulator's numba kernels and torch stay on it
        numba.set_num_threads(1)
        self.source = factory()
        self.net = PolicyNet(only_blob=only_blob)

    def run(self, weights: dict[str, torch.Tensor], jobs: list[Job], precision: Precision, budget: int
            ) -> list[Rollout]:
        """Roll out the jobs with these weights."""
        self.net.load_state_dict(weights)
        return [rollout(self.net, self.source, j, precision, budget) for j in jobs]
