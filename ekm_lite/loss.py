"""The paper's multi-step loss, the latent consistency term, and the windows they are taken on.

The loss is an L2 penalty on the head of the lifted state over an n-step open-loop rollout
(normalized units), plus, for the Extended Koopman model, the control map's two cyclic terms
and its out-of-bounds penalty. An optional latent consistency term (Lusch, Kutz & Brunton
2018) ties every rolled-out lifted state z_k to the lift of the true history that ends at step
k, so that rollouts stay where the lift puts them. Each term is returned on its own;
:func:`ekm_lite.train` weights and sums them.

Example:
    >>> import torch
    >>> from ekm_lite import DoubleWell, make_model
    >>> data = DoubleWell().dataset(n_steps=2_000, n_chains=2, cache=False, progress=False)
    >>> model = make_model("koopman", n_z=8, lift_width=16, lift_depth=1)
    >>> sampler = WindowSampler(data, history=2, max_rollout=10)
    >>> terms = multistep_loss(model, sampler.sample(batch=4, n=10))
    >>> sorted(terms), terms["head"].ndim
    (['head'], 0)
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ekm_lite.data import TrajectorySet, _window_index
from ekm_lite.models import LiftedModel

# The loss is the trainer's: ``ekm_lite.train`` is its public face.
__all__: list[str] = []


class Batch(NamedTuple):
    """Training windows: a history, the controls after it, and the truth after it."""

    y_hist: torch.Tensor  # (B, T+1, n_y)
    u_hist: torch.Tensor  # (B, T, n_u)
    u_future: torch.Tensor  # (B, n, n_u)
    head: torch.Tensor  # (B, n+1, n_head): the supervised quantities at steps T..T+n
    y_future: torch.Tensor  # (B, n, n_y): the observations after the history


class WindowSampler:
    """Random training windows from a :class:`~ekm_lite.data.TrajectorySet`.

    The trajectories are turned into tensors once; :meth:`sample` then draws chains and start
    steps with its own generator, so a seeded sampler draws the same windows on every run.

    Args:
        data: training trajectories (C chains of L steps).
        history: T, the past controls each window's history holds.
        max_rollout: the longest rollout that will be sampled (fixes the valid start steps).
        device: where the tensors live.
        generator: draws the windows (default: a generator seeded 0).
    """

    def __init__(self, data: TrajectorySet, history: int, max_rollout: int, device: str = "cpu",
                 generator: torch.Generator | None = None):
        self.y = torch.as_tensor(data.y, dtype=torch.float32, device=device)  # (C, L+1, n_y)
        self.u = torch.as_tensor(data.u, dtype=torch.float32, device=device)  # (C, L, n_u)
        self.head = torch.as_tensor(data.head, dtype=torch.float32, device=device)  # (C, L+1, h)
        self.T, self.n_max = history, max_rollout
        self.generator = generator if generator is not None else torch.Generator().manual_seed(0)
        self.n_starts = data.u.shape[1] - history - max_rollout + 1
        if self.n_starts < 1:
            raise ValueError(f"trajectories of {data.u.shape[1]} steps are too short for a "
                             f"history of {history} and rollouts of {max_rollout}")

    def sample(self, batch: int, n: int) -> Batch:
        """``batch`` random windows with rollouts of ``n <= max_rollout`` steps."""
        if not 1 <= n <= self.n_max:
            raise ValueError(f"rollout length must be in 1..{self.n_max}, got {n}")
        device = self.y.device  # indices drawn on the CPU generator, then moved
        c = torch.randint(self.y.shape[0], (batch,), generator=self.generator).to(device)
        s = torch.randint(self.n_starts, (batch,), generator=self.generator).to(device)
        T = self.T
        obs, ctl = _window_index(s, T, n)  # (B, T+n+1), (B, T+n)
        y, u = self.y[c[:, None], obs], self.u[c[:, None], ctl]
        h = self.head[c[:, None], obs[:, T:]]  # (B, n+1, n_head): the head at T..T+n
        return Batch(y[:, : T + 1], u[:, :T], u[:, T:], h, y[:, T + 1:])


def multistep_loss(model: LiftedModel, batch: Batch, generator: torch.Generator | None = None,
                   consistency_steps: int | None = None, output_weight: float = 1.0
                   ) -> dict[str, torch.Tensor]:
    """The training terms on one batch, each unweighted (normalized head units).

    Args:
        model: the model being trained.
        batch: windows from :class:`WindowSampler`.
        generator: draws the control map's sample points and the consistency steps.
        consistency_steps: None leaves out the latent consistency term; 0 uses every k = 1..n;
            m > 0 uses m distinct k drawn at random.
        output_weight: weight of the head's first ``n_out`` quantities (the predicted outputs)
            against 1 for the others, scaled to average 1 over the head; 1 weights all alike.

    Returns:
        ``{"head": ...}``, plus ``"consistency"`` when asked for, plus ``"cycle_u"``,
        ``"cycle_v"`` and ``"bounds"`` for a model with a control map.
    """
    y_hist, u_hist, u_future, head, y_future = batch
    z0 = model.lift(y_hist, u_hist)  # (B, n_z)
    z = torch.cat([z0[:, None], model.rollout_lifted(z0, u_future)], 1)  # (B, n+1, n_z)
    n_head = head.shape[-1]
    target = (head - model.head_mean) / model.head_scale  # (B, n+1, n_head)
    error = (z[..., :n_head] - target).pow(2)  # (B, n+1, n_head)
    if output_weight != 1.0:
        per_quantity = torch.ones(n_head, dtype=error.dtype, device=error.device)  # (n_head,)
        per_quantity[: model.config.n_out] = output_weight
        error = error * (per_quantity / per_quantity.mean())  # (B, n+1, n_head)
    terms = {"head": error.mean()}
    if consistency_steps is not None:
        terms["consistency"] = _latent_consistency(model, z, batch, consistency_steps,
                                                   generator)
    if hasattr(model, "control_map"):
        observed = z.reshape(-1, z.shape[-1])  # (B*(n+1), n_z)
        pick = torch.randint(observed.shape[0], (z0.shape[0],), generator=generator).to(z.device)
        terms.update(model.control_map.losses(observed[pick].detach(), generator))
    return terms


def _latent_consistency(model: LiftedModel, z: torch.Tensor, batch: Batch, n_steps: int = 0,
                        generator: torch.Generator | None = None) -> torch.Tensor:
    """Mean squared z_k - lift(history ending at k) over steps k (all, or ``n_steps`` random)
    and the n_z coordinates: the mean of ``||.||^2 / n_z``.

    ``z`` (B, n+1, n_z) holds z_0 and the rolled-out z_1..z_n; the history that ends at step k
    is y_k..y_{T+k} with u_k..u_{T+k-1}, cut from the window's observations and controls.
    """
    T, n = model.history, batch.u_future.shape[1]
    y_all = torch.cat([batch.y_hist, batch.y_future], 1)  # (B, T+n+1, n_y)
    u_all = torch.cat([batch.u_hist, batch.u_future], 1)  # (B, T+n, n_u)
    if n_steps and n_steps < n:
        k = torch.randperm(n, generator=generator)[:n_steps].to(z.device) + 1  # (m,)
    else:
        k = torch.arange(1, n + 1, device=z.device)  # (n,)
    y_k = y_all.unfold(1, T + 1, 1)[:, k]  # (B, m, n_y, T+1)
    B, m = y_k.shape[:2]
    u_k = u_all.unfold(1, T, 1)[:, k] if T else u_all.new_zeros(B, m, u_all.shape[-1], 0)
    lifted = model.lift(y_k.transpose(-1, -2).reshape(B * m, T + 1, -1),
                        u_k.transpose(-1, -2).reshape(B * m, T, -1))  # (B*m, n_z)
    return (z[:, k] - lifted.view(B, m, -1)).pow(2).mean()

