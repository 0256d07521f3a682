"""ACTOR's policy (§3.1).

Two convolutional blocks over B, concatenated with C and u, three tanh layers, and two von Mises heads for the
relative azimuth and elevation of the next camera (Eq. 1-3):

    mean azimuth   = π tanh(w_a·z + b_a)              (Eq. 2, support: the full circle)
    mean elevation = κ tanh(w_e·z + b_e), κ = π/6     (Eq. 3)

The precisions (m_a, m_e) are constants of the distribution, annealed over training from (1, 10) to (25, 50).
The sampled angles are relative to the current camera; the next camera is the rig's camera nearest to that
direction on the viewing sphere (``RigGeometry.nearest``). ``only_blob`` gives the ACTOR-ob ablation (C and u
left out).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .env import ActiveView
from .episode import SKELETON
from .state import AUX, GRID, H_BINS, W_BINS, encode

KAPPA = np.pi / 6


class PolicyNet(nn.Module):
    """(B, C, u) → mean relative azimuth and elevation (rad)."""

    def __init__(self, only_blob: bool = False, hidden: tuple[int, int] = (256, 128)) -> None:
        super().__init__()
        self.only_blob = only_blob
        J = len(SKELETON)
        self.blocks = nn.Sequential(
            nn.Conv2d(J, 16, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(16, 32, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
        )
        gh, gw = GRID
        blob = 32 * (gh // 4) * (gw // 4)
        extra = 0 if only_blob else 2 * H_BINS * W_BINS + AUX
        self.head = nn.Sequential(nn.Linear(blob + extra, hidden[0]), nn.Tanh(), nn.Linear(hidden[0], hidden[1]),
                                  nn.Tanh())
        self.out = nn.Linear(hidden[1], 2)  # w_a, b_a and w_e, b_e

    def forward(self, B: torch.Tensor, C: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """B (N, J, 27, 48), C (N, 2, 5, 9), u (N, 17) → mean azimuth (N,), mean elevation (N,)."""
        x = self.blocks(B).flatten(1)
        if not self.only_blob:
            x = torch.cat([x, C.flatten(1), u], dim=1)
        z = self.head(x)
        a = self.out(z)
        return np.pi * torch.tanh(a[:, 0]), KAPPA * torch.tanh(a[:, 1])


@dataclass
class Precision:
    """The von Mises precisions (m_a, m_e)."""

    azimuth: float = 1.0
    elevation: float = 10.0

    @classmethod
    def annealed(cls, progress: float) -> Precision:
        """Linear from (1, 10) at the start of training to (25, 50) at the end (``progress`` in [0, 1])."""
        p = float(np.clip(progress, 0.0, 1.0))
        return cls(1.0 + 24.0 * p, 10.0 + 40.0 * p)


def _tensors(view: ActiveView) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    B, C, u = encode(view)
    return torch.from_numpy(B)[None], torch.from_numpy(C)[None], torch.from_numpy(u)[None]


def von_mises_log_prob(x: torch.Tensor, mean: torch.Tensor, precision: float) -> torch.Tensor:
    """Logarithm of Eq. 1: m cos(x - μ) - log(2π I_0(m)), with log I_0(m) = log(i0e(m)) + m for stability."""
    m = torch.tensor(float(precision))
    return m * torch.cos(x - mean) - (np.log(2 * np.pi) + torch.log(torch.special.i0e(m)) + m)


class PolicySelector:
    """Picks cameras with a policy; in training mode samples and keeps each step's log-probability.

    Evaluation mode takes the distributions' means and the nearest camera not visited yet in this active-view (a
    revisit never helps at test time; in training the ε penalty teaches the same). Samples come from
    ``rng`` (numpy's von Mises sampler), so a seed fixes the whole trajectory.
    """

    def __init__(self, net: PolicyNet, precision: Precision | None = None, sample: bool = False,
                 rng: np.random.Generator | None = None, keep_inputs: bool = False) -> None:
        self.net, self.precision, self.sample = net, precision or Precision(25.0, 50.0), sample
        self.rng = rng or np.random.default_rng(0)
        self.log_probs: list[torch.Tensor] = []
        #: keep_inputs: every sampled step's network inputs and action, instead of a log-probability graph
        #: (``polypose.active.distributed``: the learner recomputes the log-probabilities)
        self.keep_inputs = keep_inputs
        self.steps: list[tuple[tuple[np.ndarray, np.ndarray, np.ndarray], float, float]] = []

    def next_camera(self, view: ActiveView) -> int:
        """The camera nearest to the sampled (or mean) direction relative to the current camera."""
        inputs = _tensors(view)
        with torch.set_grad_enabled(self.sample and not self.keep_inputs):
            mu_a, mu_e = self.net(*inputs)
        if self.sample:
            a = float(self.rng.vonmises(float(mu_a.detach()), self.precision.azimuth))
            e = float(self.rng.vonmises(float(mu_e.detach()), self.precision.elevation))
            if self.keep_inputs:
                self.steps.append((tuple(t.numpy() for t in inputs), a, e))  # type: ignore[arg-type]
            else:
                lp = von_mises_log_prob(torch.tensor(a), mu_a[0], self.precision.azimuth) + von_mises_log_prob(
                    torch.tensor(e), mu_e[0], self.precision.elevation)
                self.log_probs.append(lp)
            rel_a, rel_e = a, float(np.clip(e, -KAPPA, KAPPA))
        else:
            rel_a, rel_e = float(mu_a.detach()), float(mu_e.detach())
        g = view.episode.geometry
        cur = view.path[-1]
        return g.nearest(g.azimuth[cur] + rel_a, g.elevation[cur] + rel_e, None if self.sample else view.path)
