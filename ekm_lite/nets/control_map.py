"""The state-parameterized, bounded, approximately invertible control map h_z and its inverse.

The paper's Extended Koopman model feeds the lifted dynamics a transformed control
v = h_z(u), where h_z depends on the lifted state z, is invertible, and has a bounded range, so
that control bounds become bounds on v in the convex program and the optimal v is mapped back
by u = h_z^{-1}(v). Here h and h^{-1} are an encoder and a decoder, each a 2-layer residual net
on (z, control), trained to be inverse to each other (two cyclic-consistency losses) and to stay
in range (a quadratic penalty on out-of-bounds values), as in the paper. Controls and latent
values are in normalized units: the valid box is [-1, 1]^n_u on both sides.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from ekm_lite.nets.mlp import ResidualMLP


class ControlMap(nn.Module):
    """Encoder v = h_z(u) and decoder u = h_z^{-1}(v) on normalized controls.

    Each side is the identity plus a residual network of (z, input) whose last layer starts at
    zero, so the map starts as the identity (exactly invertible and in bounds) and learns to
    bend where the dynamics want it.

    Args:
        n_z, n_u: lifted and control dimensions.
        width, depth: each side's residual network.
        bound_decoder: penalize h^{-1}(v) outside the box too, so that h_z is a bijection of the
            box onto itself (it may bend the control, not shift it). False bounds h(u) alone:
            the image of the valid controls is then a state-dependent part of the v-box, and
            h_z may add a state-dependent offset, as a force adds to the potential's.

    Example:
        >>> h = ControlMap(n_z=4, n_u=1, width=16)
        >>> z, u = torch.zeros(3, 4), torch.full((3, 1), 0.5)
        >>> torch.allclose(h.decode(z, h.encode(z, u)), u)
        True
    """

    def __init__(self, n_z: int, n_u: int, width: int = 512, depth: int = 2,
                 bound_decoder: bool = True):
        super().__init__()
        self.n_z, self.n_u = n_z, n_u
        self.bound_decoder = bound_decoder
        self.encoder = ResidualMLP(n_z + n_u, n_u, width, depth, zero_last=True)
        self.decoder = ResidualMLP(n_z + n_u, n_u, width, depth, zero_last=True)

    def encode(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """h_z(u): (B, n_z), (B, n_u) normalized controls -> (B, n_u) transformed controls."""
        return u + self.encoder(torch.cat([z, u], -1))

    def decode(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """h_z^{-1}(v): (B, n_z), (B, n_u) transformed controls -> (B, n_u) controls."""
        return v + self.decoder(torch.cat([z, v], -1))

    def losses(self, z: torch.Tensor, generator: torch.Generator | None = None
               ) -> dict[str, torch.Tensor]:
        """The paper's invertibility and boundedness terms at random valid points.

        Samples one random valid control u and one random valid transformed control v per
        lifted state in ``z`` (observed lifted states) and returns the mean squared cyclic
        errors ``|h^-1(h(u)) - u|^2`` and ``|h(h^-1(v)) - v|^2`` and the quadratic
        out-of-bounds penalty of h(u) (and, with ``bound_decoder``, of h^-1(v)) outside [-1, 1].
        """
        shape = (z.shape[0], self.n_u)
        # sampled on the CPU (the generator's device), then moved: the same draws on any device
        u = (torch.rand(shape, generator=generator, dtype=z.dtype) * 2 - 1).to(z.device)
        v = (torch.rand(shape, generator=generator, dtype=z.dtype) * 2 - 1).to(z.device)
        hu, hinv_v = self.encode(z, u), self.decode(z, v)
        bounds = F.relu(hu.abs() - 1).pow(2)  # (B, n_u)
        if self.bound_decoder:
            bounds = bounds + F.relu(hinv_v.abs() - 1).pow(2)
        return {
            "cycle_u": (self.decode(z, hu) - u).pow(2).mean(),
            "cycle_v": (self.encode(z, hinv_v) - v).pow(2).mean(),
            "bounds": bounds.mean(),
        }
