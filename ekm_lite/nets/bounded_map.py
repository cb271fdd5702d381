"""A control map that is bounded and exactly invertible by construction, not by a penalty.

The paper's map (:class:`ekm_lite.nets.control_map.ControlMap`) is an autoencoder trained to be
invertible and to stay in range; both hold only approximately (about 1% RMS, with worst cases
far larger). This map makes both exact. For each control coordinate, given the lifted state z, ::

    v_i = c_i(z) + r_i(z) * phi(u_i; beta_i(z)),      phi(u; beta) = tanh(beta u) / tanh(beta),

with c_i = (1 - r_min) tanh(gamma_i) and r_i = r_min + (1 - r_min - ``|c_i|``) sigmoid(rho_i), so
``|c_i| + r_i <= 1`` and r_i >= r_min (the map never collapses the control's range to a point). phi
maps [-1, 1] onto itself and is strictly increasing (nearly the identity for small beta, an S-curve
for large beta), so u_i -> v_i is strictly increasing, its image [c_i - r_i, c_i + r_i] lies in
[-1, 1] for every z, and its inverse is closed form::

    u_i = atanh(w tanh(beta_i)) / beta_i,      w = (v_i - c_i) / r_i.

The image of the valid controls is a state-dependent box inside [-1, 1]^n_u
(:meth:`.BoundedControlMap.image`), so an optimizer constrains v to that box. The coordinates are
transformed independently (a diagonal map): the lifted dynamics, which see all of v, couple them.
A triangular or coupling map would couple them in the map too, but its image would no longer be
a box, and the convex program could not bound v by bounds alone.
"""

from __future__ import annotations

import torch
from torch import nn

from ekm_lite.nets.mlp import ResidualMLP

# phi is the identity in the limit beta -> 0, and its inverse loses float32 precision near the
# ends of the box as tanh(beta) -> 1: beta stays between these two
BETA_MIN, BETA_MAX = 1e-3, 3.0
R_MIN = 0.01  # the image of each control spans at least 2 R_MIN of the v-box


class BoundedControlMap(nn.Module):
    """v = h_z(u) and u = h_z^{-1}(v), exactly inverse and inside [-1, 1], for any weights.

    Args:
        n_z: lifted dimension.
        n_u: control dimension.
        width, depth: the residual network from z to the map's parameters.

    Example:
        >>> h = BoundedControlMap(n_z=4, n_u=2, width=16)
        >>> z, u = torch.randn(3, 4), torch.rand(3, 2) * 2 - 1
        >>> v = h.encode(z, u)
        >>> bool(v.abs().max() <= 1), torch.allclose(h.decode(z, v), u, atol=1e-5)
        (True, True)
    """

    bound_decoder = False  # the image is a state-dependent part of the v-box

    def __init__(self, n_z: int, n_u: int, width: int = 512, depth: int = 2):
        super().__init__()
        self.n_z, self.n_u = n_z, n_u
        self.params = ResidualMLP(n_z, 3 * n_u, width, depth, zero_last=True)
        # at the start: c = 0, r = sigmoid(4) ~ 0.98, beta ~ 0.05: nearly the identity
        self.register_buffer("offset", torch.tensor([0.0, 4.0, -4.0]).repeat_interleave(n_u))

    def _parts(self, z: torch.Tensor):
        p = self.params(z) + self.offset  # (B, 3 n_u)
        gamma, rho, b = p.split(self.n_u, -1)  # each (B, n_u)
        c = (1 - R_MIN) * torch.tanh(gamma)
        r = R_MIN + (1 - R_MIN - c.abs()) * torch.sigmoid(rho)
        beta = BETA_MIN + (BETA_MAX - BETA_MIN) * torch.sigmoid(b)
        return c, r, beta

    def image(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The box h_z([-1, 1]^n_u): (low, high), each (B, n_u), inside [-1, 1]."""
        c, r, _ = self._parts(z)
        return c - r, c + r

    def encode(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """h_z(u): (B, n_z), (B, n_u) normalized controls -> (B, n_u) transformed controls."""
        c, r, beta = self._parts(z)
        return c + r * torch.tanh(beta * u) / torch.tanh(beta)

    def decode(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """h_z^{-1}(v) for v in :meth:`image` (outside it, the nearest end of the box is used)."""
        c, r, beta = self._parts(z)
        w = ((v - c) / r).clamp(-1.0, 1.0)  # (B, n_u), in [-1, 1] inside the image
        return torch.atanh((w * torch.tanh(beta)).clamp(-1 + 1e-7, 1 - 1e-7)) / beta

    def losses(self, z: torch.Tensor, generator: torch.Generator | None = None
               ) -> dict[str, torch.Tensor]:
        """No terms: invertibility and bounds hold by construction."""
        return {}
