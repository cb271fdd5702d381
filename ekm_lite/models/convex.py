"""The Convex Koopman model: lifted dynamics convex in (z, u), an input convex network."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ekm_lite.models.base import LiftedModel, ModelConfig
from ekm_lite.nets.icnn import ICNN


@dataclass
class ConvexConfig(ModelConfig):
    """Sizes of :class:`~ekm_lite.models.convex.ConvexKoopmanModel`.

    Attributes:
        icnn_width, icnn_depth: the convex dynamics (the paper: 256, 2).
        activation: "softplus" or "relu" (both have cvxpy counterparts).
    """

    icnn_width: int = 256
    icnn_depth: int = 2
    activation: str = "softplus"

    @classmethod
    def paper(cls, **kw):
        """The paper's sizes: lifting 10 x 512, lifted state 256, ICNN 2 x 256."""
        return cls(**{"n_z": 256, "lift_width": 512, "lift_depth": 10, "icnn_width": 256,
                      "icnn_depth": 2, **kw})

    @classmethod
    def small(cls, **kw):
        """Trains in minutes on a laptop CPU: lifting 4 x 128, lifted 32, ICNN 2 x 64."""
        return cls(**{"n_z": 32, "lift_width": 128, "lift_depth": 4, "icnn_width": 64,
                      "icnn_depth": 2, **kw})


class _ConvexDynamics(nn.Module):
    """g(z, v): an ICNN on the concatenation [z, v], started near z' = z.

    The ICNN's affine pass-through W_out [z; v] is initialized to [I, 0], so long rollouts
    start stable and the convex part learns the correction.
    """

    def __init__(self, n_z: int, n_v: int, width: int, depth: int, activation: str):
        super().__init__()
        self.n_z = n_z
        self.icnn = ICNN(n_z + n_v, n_z, width, depth, activation)
        with torch.no_grad():
            self.icnn.W_out.weight.zero_()
            self.icnn.W_out.weight[:, :n_z].copy_(torch.eye(n_z))

    def forward(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """z' = g(z, v): (B, n_z), (B, n_v) -> (B, n_z), convex in (z, v)."""
        return self.icnn(torch.cat([z, v], -1))  # (B, n_z), convex in (z, v)


class ConvexKoopmanModel(LiftedModel):
    """z' = g(z, u) with g input convex: the paper's "Convex Koopman model".

    Spanbauer & Hunter (2020), "Extended Koopman Models": replacing the linear lifted dynamics
    by convex ones keeps trajectory optimization a convex program when the cost is convex and
    non-decreasing in the lifted states it charges (the relaxation z_{k+1} >= g(z_k, u_k) is
    then tight); ``dynamics(z, v)`` exposes g on normalized controls.
    """

    kind = "convex"

    def __init__(self, config: ConvexConfig):
        super().__init__(config)
        self.dynamics = _ConvexDynamics(config.n_z, config.n_u, config.icnn_width,
                                       config.icnn_depth, config.activation)

    def step_normalized(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.dynamics(z, u)
