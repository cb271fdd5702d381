"""What the three model classes share: the lift, the head, the rollout and ``predict``.

A model lifts a short history to z = phi(y_0..y_T, u_0..u_{T-1}) and steps it forward with its
own lifted dynamics; the first ``n_head`` coordinates of every lifted state are the supervised
quantities (normalized), and the first ``n_out`` of those are the predicted outputs. All torch
methods take and return float32 tensors in physical units; the normalization lives here.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
from torch import nn

from ekm_lite._checks import check_predict_inputs
from ekm_lite.data import _window_index
from ekm_lite.nets.mlp import ResidualMLP


@dataclass
class ModelConfig:
    """Sizes shared by every model class.

    Attributes:
        n_y, n_u: observation and control sizes.
        head: names of the supervised head quantities (the predicted outputs first).
        n_out: how many head quantities ``predict`` returns.
        history: T, the number of past controls the lift sees (T + 1 observations).
        n_z: lifted dimension (the paper: 256).
        lift_width, lift_depth: the lifting ResNet (the paper: 512, 10).
        observed_head: how many leading head quantities are the leading observations (the
            double well's x is its y). Their lifted coordinates are the normalized last
            observation, exactly, and the lifting network adds only the other coordinates
            (0: the network lifts every coordinate, as in the paper). With ``observed_head ==
            n_z`` there is no lifting network: z is the normalized last observation itself.
    """

    n_y: int = 1
    n_u: int = 1
    head: tuple[str, ...] = ("x", "v")
    n_out: int = 1
    history: int = 2
    n_z: int = 256
    lift_width: int = 512
    lift_depth: int = 10
    observed_head: int = 0

    def __post_init__(self):
        self.head = tuple(self.head)
        for f in fields(self):  # every size of every model class: an int, at least 1
            value = getattr(self, f.name)
            if f.type in ("int", int):
                low = 0 if f.name in ("history", "observed_head") else 1
                if isinstance(value, bool) or not isinstance(value, int) or value < low:
                    raise ValueError(f"{f.name}: must be an integer >= {low}, got {value!r}")
            elif f.type in ("bool", bool) and not isinstance(value, bool):
                raise ValueError(f"{f.name}: must be true or false, got {value!r}")
        if not 0 <= self.observed_head <= min(self.n_y, len(self.head)):
            raise ValueError(f"observed_head ({self.observed_head}) must lie in 0..min(n_y, "
                             f"len(head)) = 0..{min(self.n_y, len(self.head))}")
        if not 1 <= self.n_out <= len(self.head) <= self.n_z:
            raise ValueError(f"need 1 <= n_out ({self.n_out}) <= len(head) ({len(self.head)})"
                             f" <= n_z ({self.n_z})")
        if self.history < 0:
            raise ValueError(f"history must be >= 0, got {self.history}")

    def to_dict(self) -> dict:
        return asdict(self)


class LiftedModel(nn.Module):
    """Base class: lift, head, rollout, predict. Subclasses define ``step`` on normalized controls.

    Buffers (set by :meth:`set_normalization` from training data, stored in checkpoints):
    observation mean/scale, control bounds (the box of training controls), head mean/scale.
    """

    kind = "base"

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        c = config
        self.lift_net = None if c.n_z == c.observed_head else ResidualMLP(
            (c.history + 1) * c.n_y + c.history * c.n_u, c.n_z - c.observed_head,
            c.lift_width, c.lift_depth)  # None: z is the observation (observed_head == n_z)
        self.register_buffer("y_mean", torch.zeros(c.n_y))
        self.register_buffer("y_scale", torch.ones(c.n_y))
        self.register_buffer("u_low", -torch.ones(c.n_u))
        self.register_buffer("u_high", torch.ones(c.n_u))
        self.register_buffer("head_mean", torch.zeros(len(c.head)))
        self.register_buffer("head_scale", torch.ones(len(c.head)))

    # ------------------------------------------------------------------ normalization
    @property
    def history(self) -> int:
        return self.config.history

    @property
    def outputs(self) -> tuple[str, ...]:
        return self.config.head[: self.config.n_out]

    @property
    def u_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The box of controls the model was trained on (physical units)."""
        return self.u_low.cpu().numpy(), self.u_high.cpu().numpy()

    def set_normalization(self, y: np.ndarray, u_low, u_high, head: np.ndarray) -> None:
        """Set the normalization from training observations, the control box and head values."""
        y = y.reshape(-1, y.shape[-1])
        head = head.reshape(-1, head.shape[-1])
        self.y_mean.copy_(torch.as_tensor(y.mean(0)))
        self.y_scale.copy_(torch.as_tensor(y.std(0) + 1e-8))
        self.u_low.copy_(torch.as_tensor(np.broadcast_to(u_low, self.u_low.shape).copy()))
        self.u_high.copy_(torch.as_tensor(np.broadcast_to(u_high, self.u_high.shape).copy()))
        self.head_mean.copy_(torch.as_tensor(head.mean(0)))
        self.head_scale.copy_(torch.as_tensor(head.std(0) + 1e-8))

    def normalize_u(self, u: torch.Tensor) -> torch.Tensor:
        """Physical controls -> [-1, 1] over the training box: the box's low corner maps to
        -1, its high corner to +1, affinely in each coordinate."""
        return (2 * u - self.u_high - self.u_low) / (self.u_high - self.u_low)

    def denormalize_u(self, u: torch.Tensor) -> torch.Tensor:
        """The inverse of :meth:`normalize_u`: [-1, 1] -> physical controls."""
        return self.u_low + (u + 1) * (self.u_high - self.u_low) / 2

    # ------------------------------------------------------------------ the model
    def lift(self, y_hist: torch.Tensor, u_hist: torch.Tensor) -> torch.Tensor:
        """phi: (B, T+1, n_y), (B, T, n_u) physical -> (B, n_z) lifted state."""
        k = self.config.observed_head
        observed = (y_hist[:, -1, :k] - self.head_mean[:k]) / self.head_scale[:k]  # (B, k)
        if self.lift_net is None:  # k == n_z: the observation is the state
            return observed  # (B, n_z)
        y = (y_hist - self.y_mean) / self.y_scale  # (B, T+1, n_y)
        u = self.normalize_u(u_hist)  # (B, T, n_u)
        z = self.lift_net(torch.cat([y.flatten(1), u.flatten(1)], -1))  # (B, n_z - k)
        return torch.cat([observed, z], -1) if k else z  # (B, n_z)

    def step(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """z' from z (B, n_z) and a physical control u (B, n_u)."""
        return self.step_normalized(z, self.normalize_u(u))

    def step_normalized(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def head(self, z: torch.Tensor) -> torch.Tensor:
        """Supervised quantities of lifted states, physical units: (..., n_z) -> (..., n_head)."""
        return z[..., : len(self.config.head)] * self.head_scale + self.head_mean

    def rollout_lifted(self, z: torch.Tensor, u_future: torch.Tensor) -> torch.Tensor:
        """Lifted states z_1..z_n after z under u_future (B, n, n_u): (B, n, n_z)."""
        u = self.normalize_u(u_future)
        states = []
        for k in range(u.shape[1]):
            z = self.step_normalized(z, u[:, k])  # (B, n_z)
            states.append(z)
        return torch.stack(states, 1)

    def rollout(self, z: torch.Tensor, u_future: torch.Tensor) -> torch.Tensor:
        """Predicted outputs at the n steps after z: (B, n_z), (B, n, n_u) -> (B, n, n_out)."""
        return self.head(self.rollout_lifted(z, u_future))[..., : self.config.n_out]

    @torch.no_grad()
    def lift_histories(self, data, n: int, rng: np.random.Generator) -> torch.Tensor:
        """The lift of ``n`` random observed histories of a
        :class:`~ekm_lite.data.TrajectorySet`: (n, n_z), float32, on the CPU."""
        T = self.history
        c = rng.integers(data.y.shape[0], size=n)
        s = rng.integers(data.u.shape[1] - T, size=n)
        obs, ctl = _window_index(s, T)  # the histories alone: (n, T+1), (n, T)
        y = torch.as_tensor(data.y[c[:, None], obs], dtype=torch.float32)  # (n, T+1, n_y)
        u = torch.as_tensor(data.u[c[:, None], ctl], dtype=torch.float32)  # (n, T, n_u)
        device = self.y_mean.device
        return torch.cat([self.lift(y[i:i + 8192].to(device), u[i:i + 8192].to(device)).cpu()
                          for i in range(0, n, 8192)])

    @torch.no_grad()
    def predict(self, y_hist, u_hist, u_future) -> np.ndarray:
        """The project's convention, numpy in and out: (B, n, n_out) float64.

        Raises:
            ValueError: wrong shapes, NaN / inf, or controls outside the training box.
        """
        y_hist, u_hist, u_future = check_predict_inputs(
            y_hist, u_hist, u_future, self.history, self.config.n_y, self.config.n_u,
            self.u_bounds, bounds_context=" (the control box the model was trained on)")
        device = self.y_mean.device
        t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)  # noqa: E731
        out = self.rollout(self.lift(t(y_hist), t(u_hist)), t(u_future))
        return out.double().cpu().numpy()
