"""Training ACTOR with REINFORCE (§3.2, §4 "Training"), annotation-free.

Per update: a batch of 5 active-sequences of 10 active-views each (B = 10 camera locations per active-view); the
policy samples cameras, the environment pays Eq. 4's rewards; each step's return (the rewards still to come in its
active-view) is normalised to zero mean and unit variance over the batch; the loss is -Σ log π(a) · return. Adam.
The von Mises precisions are annealed linearly from (1, 10) to (25, 50); the learning rate is halved at 40 % and
80 % of training (the paper halves it twice; its 5e-7 suits 75k episodes of its network, ours starts at 1e-4 for
a few thousand).

Ground truth: the training loop only ever receives ``Episode`` objects, which have no 3D truth
(``training_episode`` drops it); ``train`` checks the type of every episode it gets. Early stopping uses the mean
return on validation episodes (also annotation-free), not their errors.

Checkpoints (``<out>/checkpoint.pt``, written atomically every ``checkpoint_every`` updates) hold the network,
the optimiser, the update count, the curve and the random states: a killed run resumes where it stopped.
"""

from __future__ import annotations

import io
import json
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..io.atomic import atomic_write_bytes
from ..options import check_options
from .env import RewardOptions, run_sequence
from .episode import Episode, Truth
from .policy import PolicyNet, PolicySelector, Precision

EpisodeSource = Callable[[np.random.Generator, int], Episode]
"""(rng, index) → a training episode"""


@dataclass(frozen=True)
class TrainOptions:
    """How to train.

    Attributes
    ----------
    updates : int
        Policy updates (each on ``batch_sequences`` active-sequences).
    batch_sequences : int
    budget : int
        B, camera locations per active-view (initial included).
    learning_rate : float
    only_blob : bool
        ACTOR-ob: the policy sees only B.
    seed : int
    checkpoint_every, validate_every : int
        In updates.
    """

    updates: int = 600
    batch_sequences: int = 5
    budget: int = 10
    learning_rate: float = 1e-4
    only_blob: bool = False
    seed: int = 0
    checkpoint_every: int = 20
    validate_every: int = 50

    def __post_init__(self) -> None:
        check_options(self, positive=("learning_rate",),
                      at_least={"updates": 1, "batch_sequences": 1, "budget": 1, "checkpoint_every": 1,
                                "validate_every": 1})


@dataclass
class TrainState:
    """What a checkpoint holds besides the weights."""

    update: int = 0
    curve: list[dict[str, float]] = field(default_factory=list)
    best_val_return: float = -np.inf
    elapsed_s: float = 0.0


def _check_episode(ep: object) -> Episode:
    if isinstance(ep, Truth) or not isinstance(ep, Episode):
        raise TypeError(f"training takes annotation-free Episode objects only, got {type(ep).__name__}")
    return ep


def reinforce_loss(log_probs: Sequence[torch.Tensor], returns: Sequence[float]) -> torch.Tensor:
    """-Σ log π · normalised return over a batch of steps (returns normalised to mean 0, sd 1)."""
    g = torch.tensor(returns, dtype=torch.float32)
    g = (g - g.mean()) / (g.std() + 1e-8) if len(g) > 1 else g * 0
    return -(torch.stack(list(log_probs)) * g).sum() / max(len(g), 1)


def returns_to_go(rewards: Sequence[float]) -> list[float]:
    """Σ_{s ≥ t} r_s for every step t of one active-view."""
    return list(np.cumsum(rewards[::-1])[::-1]) if len(rewards) else []


def collect(net: PolicyNet, episodes: Sequence[Episode], precision: Precision, budget: int,
            rng: np.random.Generator) -> tuple[list[torch.Tensor], list[float], dict[str, float]]:
    """Run the sampling policy on episodes: log-probabilities, returns and batch statistics."""
    log_probs: list[torch.Tensor] = []
    returns: list[float] = []
    total, done, cams = [], [], []
    for ep in episodes:
        sel = PolicySelector(net, precision, sample=True, rng=rng)
        res = run_sequence(_check_episode(ep), sel, budget=budget, rewards=RewardOptions())
        for r in res.rewards:
            returns += returns_to_go(r)
            total.append(float(np.sum(r)))
        log_probs += sel.log_probs
        done += list(res.completed)
        cams.append(res.mean_cameras)
    return log_probs, returns, {"return": float(np.mean(total)), "completed": float(np.mean(done)),
                                "cameras": float(np.mean(cams))}


def _collect_with(collector: Any, net: PolicyNet, update: int, precision: Precision, opts: TrainOptions
                  ) -> tuple[list[torch.Tensor], list[float], dict[str, float]]:
    from .distributed import Job
    from .distributed import log_probs as recompute

    jobs = [Job(opts.seed, update, k, opts.batch_sequences) for k in range(opts.batch_sequences)]
    rollouts = collector.collect(net, jobs, precision, opts.budget)
    returns = [g for r in rollouts for view in r.rewards for g in returns_to_go(view)]
    total = [float(np.sum(view)) for r in rollouts for view in r.rewards]
    stats = {"return": float(np.mean(total)), "completed": float(np.mean([c for r in rollouts for c in r.completed])),
             "cameras": float(np.mean([r.mean_cameras for r in rollouts]))}
    return recompute(net, rollouts, precision), returns, stats


def validate(net: PolicyNet, episodes: Sequence[Episode], budget: int) -> dict[str, float]:
    """Mean return, completion and cameras per active-view of the deterministic policy (no truth)."""
    total, done, cams = [], [], []
    for ep in episodes:
        res = run_sequence(_check_episode(ep), PolicySelector(net), budget=budget)
        total += [float(np.sum(r)) for r in res.rewards]
        done += list(res.completed)
        cams.append(res.mean_cameras)
    return {"val_return": float(np.mean(total)), "val_completed": float(np.mean(done)),
            "val_cameras": float(np.mean(cams))}


def _save(path: Path, net: PolicyNet, opt: torch.optim.Optimizer, state: TrainState, options: TrainOptions,
          rng: np.random.Generator) -> None:
    buf = io.BytesIO()
    torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "state": asdict(state), "options": asdict(options),
                "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "py_rng": random.getstate()}, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_policy(path: str | Path) -> PolicyNet:
    """A trained policy from ``policy.pt`` or ``checkpoint.pt``."""
    doc = torch.load(Path(path), weights_only=False)
    net = PolicyNet(only_blob=bool(doc["options"]["only_blob"]))
    net.load_state_dict(doc["net"])
    net.eval()
    return net


def train(source: EpisodeSource, validation: Sequence[Episode], out: str | Path, options: TrainOptions | None = None,
          progress: Callable[[TrainState], None] | None = None, init: str | Path | None = None,
          collector: Any = None) -> tuple[PolicyNet, TrainState]:
    """Train (or resume) a policy; writes ``checkpoint.pt``, ``policy.pt`` (best on validation), ``curve.json``.

    ``init``: start from a trained policy (fine-tuning, e.g. a dome policy on drone scenes, §4.3) unless a checkpoint
    of this run exists. ``collector``: a ``polypose.active.distributed`` collector (local or Ray actors) that rolls
    the episodes out with per-episode random streams; None = this process with one sequential stream (``source``).
    """
    opt_ = options or TrainOptions()
    out = Path(out)
    torch.manual_seed(opt_.seed)
    rng = np.random.default_rng(opt_.seed)
    net = PolicyNet(only_blob=opt_.only_blob)
    optim = torch.optim.Adam(net.parameters(), lr=opt_.learning_rate)
    state = TrainState()
    ckpt = out / "checkpoint.pt"
    if init is not None and not ckpt.is_file():
        net.load_state_dict(load_policy(init).state_dict())
    if ckpt.is_file():
        doc = torch.load(ckpt, weights_only=False)
        net.load_state_dict(doc["net"])
        optim.load_state_dict(doc["opt"])
        state = TrainState(**doc["state"])
        rng.bit_generator.state = doc["rng"]
        torch.set_rng_state(doc["torch_rng"])
        random.setstate(doc["py_rng"])
    validation = [_check_episode(e) for e in validation]
    t0 = time.perf_counter() - state.elapsed_s
    while state.update < opt_.updates:
        frac = state.update / opt_.updates
        for g in optim.param_groups:
            g["lr"] = opt_.learning_rate * (0.5 if frac >= 0.4 else 1.0) * (0.5 if frac >= 0.8 else 1.0)
        if collector is None:
            episodes = [source(rng, state.update * opt_.batch_sequences + k) for k in range(opt_.batch_sequences)]
            log_probs, returns, stats = collect(net, episodes, Precision.annealed(frac), opt_.budget, rng)
        else:
            log_probs, returns, stats = _collect_with(collector, net, state.update, Precision.annealed(frac), opt_)
        if log_probs:
            loss = reinforce_loss(log_probs, returns)
            optim.zero_grad()
            loss.backward()
            optim.step()
        state.update += 1
        state.elapsed_s = time.perf_counter() - t0
        row: dict[str, float] = {"update": state.update, "elapsed_s": round(state.elapsed_s, 1), **stats}
        if state.update % opt_.validate_every == 0 or state.update == opt_.updates:
            row |= validate(net, validation, opt_.budget)
            if row["val_return"] > state.best_val_return:
                state.best_val_return = row["val_return"]
                _save(out / "policy.pt", net, optim, state, opt_, rng)
        state.curve.append(row)
        if state.update % opt_.checkpoint_every == 0 or state.update == opt_.updates:
            _save(ckpt, net, optim, state, opt_, rng)
            atomic_write_bytes(out / "curve.json", json.dumps(state.curve).encode())
        if progress is not None:
            progress(state)
    return net, state


def plot_curve(curve: list[dict[str, Any]], path: str | Path) -> Path:
    """Training curve: running return and completion per update, validation return."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    u = np.array([r["update"] for r in curve])
    ret = np.array([r["return"] for r in curve])
    k = max(1, len(ret) // 30)
    smooth = np.convolve(ret, np.ones(k) / k, mode="valid")
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(u, ret, alpha=0.3, label="batch return")
    ax[0].plot(u[k - 1:], smooth, label=f"running mean ({k})")
    val = [(r["update"], r["val_return"]) for r in curve if "val_return" in r]
    if val:
        ax[0].plot(*zip(*val, strict=True), "o-", label="validation (deterministic)")
    ax[0].set_xlabel("update")
    ax[0].set_ylabel("return per active-view")
    ax[0].legend()
    ax[1].plot(u, [r["cameras"] for r in curve], alpha=0.5, label="cameras per active-view")
    ax[1].plot(u, [r["completed"] * 10 for r in curve], alpha=0.5, label="completed x 10")
    ax[1].set_xlabel("update")
    ax[1].legend()
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
