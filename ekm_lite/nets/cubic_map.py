"""A control map bounded and strictly increasing by construction, cubic in each control.

For each control coordinate i, given the lifted state z, ::

    v_i = c_i(z) + r_i(z) psi(u_i; a_i(z), b_i(z)),   psi(u; a, b) = u + a (u^2 - 1) + b (u^3 - u).

psi(-1) = -1, psi(1) = 1 and psi'(u) = 1 + 2 a u + b (3 u^2 - 1) >= 1 - 2 abs(a) - 2 abs(b), so
with abs(a), abs(b) <= ``A_MAX`` (0.24) psi is strictly increasing on [-1, 1] (psi' >= 0.04) and
maps it onto itself; with abs(c) + r <= 1 and r >= ``R_MIN`` every control's image [c - r, c + r]
lies in [-1, 1], for every z and any weights. The inverse is the root of a monotone cubic, found
by bisection to float precision.

The four parameters are not a network's raw outputs. They are read off an encoder
e(z, u) = gain (u + f(z, u)), f a residual network of (z, u) as in the paper's map, at four
controls (every coordinate at once): u = -1, 0, 1/2 and 1. The ends give c and r, the middle a,
u = 1/2 gives b; then each is clipped into the valid set. So the map is the cubic through four
values of an encoder, made valid. That is what lets a trained autoencoder model keep its
encoder: ``ekm-lite train --set control_map=bounded_cubic --init CHECKPOINT`` copies
it into f (gain 1 / S, S its reach), with no fit.
"""

from __future__ import annotations

import torch
from torch import nn

from ekm_lite.nets.mlp import ResidualMLP

_A_MAX = 0.24  # |a|, |b| <= _A_MAX keeps _psi' >= 1 - 4 _A_MAX = 0.04 on [-1, 1]
_R_MIN = 0.01  # the image of each control spans at least 2 _R_MIN of the v-box
_KNOTS = (-1.0, 0.0, 0.5, 1.0)  # the controls the encoder is read at
_BISECTIONS = 40  # halvings of [-1, 1] in decode: below float64 resolution near 1


def _psi(u: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The normalized cubic u + a (u^2 - 1) + b (u^3 - u): _psi(+-1) = +-1."""
    return u + a * (u * u - 1) + b * (u * u * u - u)


class CubicBoundedMap(nn.Module):
    """v = h_z(u) cubic and increasing in each control, inside [-1, 1] for any weights.

    Args:
        n_z: lifted dimension.
        n_u: control dimension.
        width, depth: the residual network f of the encoder e(z, u) = gain (u + f(z, u)).

    The buffer ``gain`` (n_u,) is 1 for a fresh map, which then starts as the identity.

    Example:
        >>> h = CubicBoundedMap(n_z=4, n_u=2, width=16)
        >>> z, u = torch.randn(3, 4), torch.rand(3, 2) * 2 - 1
        >>> v = h.encode(z, u)
        >>> bool(v.abs().max() <= 1), torch.allclose(h.decode(z, v), u, atol=1e-5)
        (True, True)
    """

    bound_decoder = False  # the image is a state-dependent part of the v-box

    def __init__(self, n_z: int, n_u: int, width: int = 512, depth: int = 2):
        super().__init__()
        self.n_z, self.n_u = n_z, n_u
        self.encoder = ResidualMLP(n_z + n_u, n_u, width, depth, zero_last=True)
        self.register_buffer("gain", torch.ones(n_u))

    def knot_values(self, z: torch.Tensor) -> list[torch.Tensor]:
        """The encoder at u = -1, 0, 1/2, 1 (every coordinate): four (B, n_u) tensors."""
        values = []
        for s in _KNOTS:
            u = torch.full((z.shape[0], self.n_u), s, dtype=z.dtype, device=z.device)
            values.append(self.gain * (u + self.encoder(torch.cat([z, u], -1))))  # (B, n_u)
        return values

    def parts(self, z: torch.Tensor):
        """(c, r, a, b), each (B, n_u), clipped into the set where the map is valid."""
        low, mid, half, high = self.knot_values(z)
        c = ((high + low) / 2).clamp(-(1 - _R_MIN), 1 - _R_MIN)
        r = torch.minimum(((high - low) / 2).clamp(min=_R_MIN), 1 - c.abs())
        a = ((c - mid) / r).clamp(-_A_MAX, _A_MAX)  # _psi(0) = -a
        b = ((0.5 - 0.75 * a - (half - c) / r) * 8 / 3).clamp(-_A_MAX, _A_MAX)  # _psi(1/2)
        return c, r, a, b

    def image(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The box h_z([-1, 1]^n_u): (low, high), each (B, n_u), inside [-1, 1]."""
        c, r, _, _ = self.parts(z)
        return c - r, c + r

    def encode(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """h_z(u): (B, n_z), (B, n_u) normalized controls -> (B, n_u) transformed controls."""
        c, r, a, b = self.parts(z)
        return c + r * _psi(u, a, b)

    def decode(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """h_z^{-1}(v) for v in :meth:`image` (outside it, the nearest end of the box is used)."""
        c, r, a, b = self.parts(z)
        w = ((v - c) / r).clamp(-1.0, 1.0)  # (B, n_u): _psi(u) = w has one root in [-1, 1]
        low, high = -torch.ones_like(w), torch.ones_like(w)
        for _ in range(_BISECTIONS):
            mid = (low + high) / 2
            below = _psi(mid, a, b) < w
            low, high = torch.where(below, mid, low), torch.where(below, high, mid)
        return (low + high) / 2

    def losses(self, z: torch.Tensor, generator: torch.Generator | None = None
               ) -> dict[str, torch.Tensor]:
        """No terms: bounds and invertibility hold by construction."""
        return {}
