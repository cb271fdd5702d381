"""Dense residual MLP: the lifting network phi and the control map's encoder and decoder."""

from __future__ import annotations

import torch
from torch import nn


class ResidualMLP(nn.Module):
    """x -> Linear -> ``depth`` residual layers h <- h + act(W h + b) -> Linear -> y.

    He et al. (2016) "Deep residual learning"; the paper's lifting function is a 10-layer
    residual network of width 512. Each residual layer is one dense layer of ``width`` units,
    so gradients reach the input through the identity paths of every layer.

    Example:
        >>> net = ResidualMLP(n_in=5, n_out=3, width=16, depth=4)
        >>> net(torch.zeros(2, 5)).shape
        torch.Size([2, 3])
    """

    def __init__(self, n_in: int, n_out: int, width: int = 512, depth: int = 10,
                 zero_last: bool = False):
        super().__init__()
        if min(n_in, n_out, width) < 1 or depth < 0:
            raise ValueError(f"bad sizes: n_in={n_in}, n_out={n_out}, width={width}, "
                             f"depth={depth}")
        self.inp = nn.Linear(n_in, width)
        self.layers = nn.ModuleList(nn.Linear(width, width) for _ in range(depth))
        self.out = nn.Linear(width, n_out)
        self.act = nn.SiLU()
        for layer in self.layers:  # small residual branches: the net starts near linear
            nn.init.normal_(layer.weight, std=0.5 / width**0.5)
            nn.init.zeros_(layer.bias)
        if zero_last:  # the output starts at zero (used for residual corrections)
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, n_in) -> (B, n_out)."""
        h = self.inp(x)  # (B, width)
        for layer in self.layers:
            h = h + self.act(layer(h))  # (B, width)
        return self.out(h)  # (B, n_out)
