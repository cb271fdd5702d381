"""The test problems the test files share (as torchdiffeq's tests/problems.py): tiny models,
tiny datasets and one weight randomizer.

Import it from a test file as ``from problems import tiny_double_well`` (pytest puts
``tests/`` on the path). Everything here is small enough for a test to build in well under a
second on one core.
"""

from __future__ import annotations

import numpy as np
import torch

from ekm_lite.data import TrajectorySet
from ekm_lite.models import LiftedModel, make_model
from ekm_lite.systems import DoubleWell

#: The sizes of :func:`tiny_model`: every kind, then what each kind adds.
TINY_SIZES = {"n_z": 8, "lift_width": 16, "lift_depth": 2}
TINY_KIND_SIZES = {"koopman": {}, "convex": {"icnn_width": 8},
                   "extended": {"icnn_width": 8, "map_width": 8}}


def tiny_model(kind: str, seed: int = 0, u_box: float | None = None,
               **overrides) -> LiftedModel:
    """A fresh model of ``kind`` ("koopman", "convex" or "extended"), float32, eval mode.

    Torch is seeded with ``seed`` first, so the same call gives the same weights. The sizes are
    :data:`TINY_SIZES` and :data:`TINY_KIND_SIZES`; ``overrides`` change any config field
    (``n_y``, ``history``, ``control_map``, ...). ``u_box=5.0`` sets the control box to
    [-5, 5] (the double well's) without fitting the rest of the normalization; by default the
    box is the model's own [-1, 1] (``train`` fits the normalization to its data anyway).
    """
    torch.manual_seed(seed)
    model = make_model(kind, "small", **{**TINY_SIZES, **TINY_KIND_SIZES[kind], **overrides})
    if u_box is not None:
        model.u_low.fill_(-u_box)
        model.u_high.fill_(u_box)
    return model.float().eval()


def tiny_double_well(n_steps: int = 4_000, n_chains: int = 4, seed: int = 0) -> TrajectorySet:
    """The paper's double-well data, small: ``n_chains`` chains of ``n_steps // n_chains``
    steps (|u| <= 5), simulated afresh (no cache, no progress bar; 4,000 steps take ms)."""
    return DoubleWell().dataset(n_steps=n_steps, n_chains=n_chains, seed=seed, cache=False,
                                progress=False)


def random_trajectories(n_chains: int = 3, n_steps: int = 40, n_u: int = 2,
                        seed: int = 0) -> TrajectorySet:
    """Trajectories of no system: y ~ N(0, 1) (one observation, also the head "x"), controls
    uniform in [-1, 1]^n_u. For checks that need only shapes and a control box."""
    rng = np.random.default_rng(seed)
    y = rng.normal(size=(n_chains, n_steps + 1, 1))
    return TrajectorySet(y, rng.uniform(-1, 1, (n_chains, n_steps, n_u)), y.copy(), ("x",))


def randomize(module: torch.nn.Module, scale: float = 1.0, seed: int = 0,
              replace: bool = False) -> torch.nn.Module:
    """Move every parameter of ``module`` away from its initialization, in place; ``module``.

    The checks of a network must not rely on its start (the control maps start as the
    identity, which cannot tell encode from decode, or a map from no map).

    Args:
        scale: with ``replace=False`` every parameter gets ``scale * N(0, 1)`` added; with
            ``replace=True`` it is drawn afresh: matrices ``N(0, (scale / sqrt(fan_in))^2)``,
            vectors ``N(0, scale^2)`` (large random weights, far from any start).
        seed: seeds the draw (a generator of its own: the global torch generator is left alone).
    """
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            noise = torch.randn(p.shape, generator=generator, dtype=p.dtype).to(p.device)
            if not replace:
                p.add_(scale * noise)
            elif p.ndim > 1:
                p.copy_(noise * scale / p.shape[-1] ** 0.5)
            else:
                p.copy_(noise * scale)
    return module


def quick_config(**overrides):
    """A :class:`~ekm_lite.TrainConfig` that trains in about a second: 30 steps of 16 windows,
    rollouts 3 -> 6, a log entry and a checkpoint every 10 steps."""
    from ekm_lite.train import TrainConfig

    return TrainConfig(**{"steps": 30, "batch": 16, "rollout_start": 3, "rollout_end": 6,
                          "log_every": 10, "checkpoint_every": 10, **overrides})
