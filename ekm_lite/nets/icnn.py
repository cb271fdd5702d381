"""Input convex neural network: every output is a convex function of every input.

Amos, Xu & Kolter (2017), "Input convex neural networks". Convexity holds by construction::

    s_1     = act(W_0 x + b_0)
    s_{l+1} = act(sum_{j<=l} U_{l,j} s_j + W_l x + b_l)        U_{l,j} >= 0
    g(x)    = sum_j U_{out,j} s_j + W_out x + b_out               U_{out,j} >= 0

with ``act`` convex and non-decreasing (softplus or ReLU). A non-negative combination of convex
functions is convex, a convex non-decreasing function of a convex function is convex, and the
``W x`` terms are affine, so every output is convex in x. The hidden-to-hidden and
hidden-to-output weights U are kept non-negative by a reparameterization, U = softplus(raw),
not by a penalty, so convexity holds at every step of training. As in the paper, the inputs
(and every earlier hidden layer) feed every later layer. Both activations have cvxpy
counterparts (softplus: ``cp.logistic``; ReLU: ``cp.pos``), so a trained network can be
written into a convex program.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

_ACTIVATIONS = {"softplus": F.softplus, "relu": F.relu}


class ICNN(nn.Module):
    """Densely connected input convex network.

    Args:
        n_in: input size (for the lifted dynamics: n_z + n_u).
        n_out: output size (n_z).
        width: hidden units per layer (the paper: 256).
        depth: hidden layers (the paper: 2).
        activation: "softplus" or "relu".
        out_scale: initial scale of the convex part's output (small: the linear part dominates
            at the start of training).

    Example:
        >>> g = ICNN(n_in=3, n_out=2, width=8)
        >>> g(torch.zeros(4, 3)).shape
        torch.Size([4, 2])
    """

    def __init__(self, n_in: int, n_out: int, width: int = 256, depth: int = 2,
                 activation: str = "softplus", out_scale: float = 0.1):
        super().__init__()
        if activation not in _ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; choose from "
                             f"{sorted(_ACTIVATIONS)}")
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self.activation = activation
        self.act = _ACTIVATIONS[activation]
        self.W = nn.ModuleList(nn.Linear(n_in, width) for _ in range(depth))  # x -> layer l
        self.W_out = nn.Linear(n_in, n_out)
        # U[l][j]: hidden layer j -> hidden layer l+1 (j <= l), stored as raw parameters
        self.U = nn.ParameterList(
            nn.Parameter(torch.empty(width, width * (k + 1))) for k in range(depth - 1))
        self.U_out = nn.Parameter(torch.empty(n_out, width * depth))
        for raw in self.U:  # softplus(raw) ~ 1 / fan_in at the start
            nn.init.constant_(raw, _inv_softplus(1.0 / raw.shape[1]))
        nn.init.constant_(self.U_out, _inv_softplus(out_scale / self.U_out.shape[1]))

    @staticmethod
    def positive(raw: torch.Tensor) -> torch.Tensor:
        """The non-negative weights a raw parameter stands for."""
        return F.softplus(raw)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, n_in) -> (B, n_out), every output convex in x."""
        hidden = [self.act(self.W[0](x))]  # (B, width)
        for k, raw in enumerate(self.U):
            s = torch.cat(hidden, -1) @ self.positive(raw).T  # (B, width), non-negative mix
            hidden.append(self.act(s + self.W[k + 1](x)))
        return torch.cat(hidden, -1) @ self.positive(self.U_out).T + self.W_out(x)  # (B, n_out)


def _inv_softplus(y: float) -> float:
    return float(torch.log(torch.expm1(torch.tensor(y, dtype=torch.float64))))
