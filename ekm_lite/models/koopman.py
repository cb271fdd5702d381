"""The traditional deep Koopman model: a learned lifting with linear lifted dynamics."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ekm_lite.models.base import LiftedModel, ModelConfig


@dataclass
class KoopmanConfig(ModelConfig):
    """Sizes of :class:`~ekm_lite.models.koopman.KoopmanModel`.

    See :class:`~ekm_lite.models.base.ModelConfig`.
    """

    @classmethod
    def paper(cls, **kw) -> KoopmanConfig:
        """The paper's sizes: lifting ResNet 10 x 512, lifted state 256."""
        return cls(**{"n_z": 256, "lift_width": 512, "lift_depth": 10, **kw})

    @classmethod
    def small(cls, **kw) -> KoopmanConfig:
        """Trains in minutes on a laptop CPU: lifting 4 x 128, lifted state 32."""
        return cls(**{"n_z": 32, "lift_width": 128, "lift_depth": 4, **kw})


class KoopmanModel(LiftedModel):
    """z' = A z + B u: the paper's "traditional Koopman model" with a deep lifting.

    Spanbauer & Hunter (2020), "Extended Koopman Models", section "Architecture": the same
    lifting ResNet as the other two classes, with the input convex network replaced by a
    linear layer. A starts at the identity.
    """

    kind = "koopman"

    def __init__(self, config: KoopmanConfig):
        super().__init__(config)
        self.A = nn.Linear(config.n_z, config.n_z, bias=False)
        self.B = nn.Linear(config.n_u, config.n_z, bias=True)
        nn.init.eye_(self.A.weight)
        nn.init.normal_(self.B.weight, std=0.01)
        nn.init.zeros_(self.B.bias)

    def step_normalized(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.A(z) + self.B(u)  # (B, n_z)
