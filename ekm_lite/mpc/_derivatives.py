"""The trained networks as the MPC programs see them: one float64 graph, its derivatives.

Internal to :mod:`ekm_lite.mpc`: the ICNN controllers' IPOPT program evaluates and
differentiates an :class:`AffineNet`, and the CCP writes the same graph into cvxpy
(``ekm_lite.mpc._ccp``); both read the torch weights through :meth:`AffineNet.from_icnn` and
:meth:`AffineNet.from_residual_mlp` only.

Both networks the ICNN controllers differentiate, the ICNN g(z, v) and the control map's
decoder, are *affine-elementwise* graphs: every hidden layer applies an elementwise activation
to an affine function of the input x and of all earlier hidden layers, and the output is affine
in them. For such a graph the Hessian of a weighted output w . y has a closed form. With
P_l = d pre_l / dx the Jacobian of layer l's pre-activation and delta_l = d(w . y) / d s_l the
adjoint of its activations, ::

    d^2 (w . y) / dx^2 = sum_l P_l^T diag(delta_l * act''(pre_l)) P_l,

because every other node is affine (Pearlmutter 1994 and the Gauss-Newton literature use the
same decomposition). One forward pass gives y and the P_l (forward mode), one backward pass the
adjoints, so the Jacobians and Hessians of a whole horizon come from a few batched products.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ekm_lite.nets.icnn import ICNN
from ekm_lite.nets.mlp import ResidualMLP


def float64(t) -> np.ndarray:
    """A torch tensor (or parameter) as a float64 numpy array, detached."""
    return t.detach().double().cpu().numpy()


def _sigmoid(s: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * s))  # overflow-free


def _softplus(s):
    e = _sigmoid(s)
    return np.logaddexp(0.0, s), e, e * (1 - e)


def _relu(s):
    return np.maximum(s, 0.0), (s > 0).astype(s.dtype), np.zeros_like(s)


def _silu(s):
    e = _sigmoid(s)
    return s * e, e * (1 + s * (1 - e)), e * (1 - e) * (2 + s * (1 - 2 * e))


#: activation -> (act, act', act''), each a function of a pre-activation array.
ACTIVATION_DERIVATIVES = {"softplus": _softplus, "relu": _relu, "silu": _silu}


@dataclass(frozen=True)
class AffineNet:
    """A network whose layer l computes s_l = act(A_l [x, s_1, .., s_{l-1}] + b_l).

    Attributes:
        layers: (A_l, b_l) per hidden layer; A_l has n_in + sum of earlier widths columns.
        out: (A, b) of the output y = A [x, s_1, .., s_L] + b.
        activation: a key of :data:`ACTIVATION_DERIVATIVES`.
    """

    layers: tuple
    out: tuple
    activation: str

    @classmethod
    def from_icnn(cls, icnn: ICNN) -> AffineNet:
        """The ICNN's graph in float64: layer l reads x through W_l and the earlier hidden
        layers through the non-negative weights ``icnn.positive(U_l)``.

        Example:
            >>> net = AffineNet.from_icnn(ICNN(3, 2, width=4, depth=2))
            >>> [A.shape for A, _ in net.layers], net.out[0].shape   # columns: x, s_1, ..
            ([(4, 3), (4, 7)], (2, 11))
        """
        layers = [(float64(icnn.W[0].weight), float64(icnn.W[0].bias))]
        for layer, raw in zip(icnn.W[1:], icnn.U, strict=True):  # U reads s_1..s_k
            layers.append((np.hstack([float64(layer.weight), float64(icnn.positive(raw))]),
                           float64(layer.bias)))
        out = (np.hstack([float64(icnn.W_out.weight), float64(icnn.positive(icnn.U_out))]),
               float64(icnn.W_out.bias))
        return cls(tuple(layers), out, icnn.activation)

    @classmethod
    def from_residual_mlp(cls, net: ResidualMLP) -> AffineNet:
        """A SiLU ResidualMLP, h_l = h_0 + sum_{j<l} s_j with h_0 = W_in x + b_in, in float64."""
        W_in, b_in = float64(net.inp.weight), float64(net.inp.bias)
        layers = []
        for k, layer in enumerate(net.layers):
            W, b = float64(layer.weight), float64(layer.bias)
            layers.append((np.hstack([W @ W_in] + [W] * k), W @ b_in + b))
        W_out, b_out = float64(net.out.weight), float64(net.out.bias)
        out = (np.hstack([W_out @ W_in] + [W_out] * len(net.layers)), W_out @ b_in + b_out)
        return cls(tuple(layers), out, "silu")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """y (B, n_out) of inputs x (B, n_in)."""
        act = ACTIVATION_DERIVATIVES[self.activation]
        acts = x
        for A, b in self.layers:
            acts = np.concatenate([acts, act(acts @ A.T + b)[0]], -1)
        A, b = self.out
        return acts @ A.T + b

    def forward(self, x: np.ndarray) -> tuple[np.ndarray, tuple]:
        """y (B, n_out) of inputs x (B, n_in) and each layer's act' there, for :meth:`vjp`."""
        act = ACTIVATION_DERIVATIVES[self.activation]
        acts, slopes = x, []
        for A, b in self.layers:
            s, d1, _ = act(acts @ A.T + b)  # (B, w)
            slopes.append(d1)
            acts = np.concatenate([acts, s], -1)
        A, b = self.out
        return acts @ A.T + b, tuple(slopes)

    def vjp(self, slopes: tuple, adjoint: np.ndarray) -> np.ndarray:
        """Adjoints (R, n_in) of the input of one point (B = 1) from adjoints (R, n_out) of
        its output: R rows of ``adjoint @ dy/dx`` at once, by one backward pass.

        Example:
            >>> net = AffineNet.from_icnn(ICNN(3, 2, width=4, depth=2))
            >>> x = np.ones((1, 3))
            >>> _, slopes = net.forward(x)
            >>> bool(np.allclose(net.vjp(slopes, np.eye(2)), net.linearize(x).jacobian[0]))
            True
        """
        adjoint = adjoint @ self.out[0]  # d / d [x, s_1, ..]: (R, k)
        widths = [A.shape[0] for A, _ in self.layers]
        offset = adjoint.shape[1] - sum(widths)  # n_in
        ends = np.cumsum([offset, *widths])
        for (A, _), d1, start, end in zip(reversed(self.layers), reversed(slopes),
                                          reversed(ends[:-1]), reversed(ends[1:]), strict=True):
            adjoint = adjoint[:, :start] + (adjoint[:, start:end] * d1) @ A  # through layer
        return adjoint  # (R, n_in)

    def linearize(self, x: np.ndarray) -> Linearization:
        """Values and Jacobians of a batch x (B, n_in), with what a Hessian needs later."""
        act = ACTIVATION_DERIVATIVES[self.activation]
        B, n_in = x.shape
        acts = x  # (B, k): [x, s_1, ..] so far
        jac = np.tile(np.eye(n_in), (B, 1, 1))  # d acts / dx: (B, k, n_in)
        saved = []
        for A, b in self.layers:
            pre = acts @ A.T + b  # (B, w)
            P = A @ jac  # d pre / dx: (B, w, n_in)
            s, d1, d2 = act(pre)
            saved.append((P, d1, d2, acts.shape[1]))
            acts = np.concatenate([acts, s], -1)
            jac = np.concatenate([jac, d1[..., None] * P], 1)
        A_out, b_out = self.out
        return Linearization(acts @ A_out.T + b_out, A_out @ jac, tuple(saved))

    def hessian(self, lin: Linearization, weights: np.ndarray) -> np.ndarray:
        """d^2 (w . y) / dx^2 (B, n_in, n_in) at a linearization, for weights (B, n_out)."""
        adjoint = weights @ self.out[0]  # d(w . y) / d acts: (B, k)
        B, _, n_in = lin.jacobian.shape
        H = np.zeros((B, n_in, n_in))
        for (P, d1, d2, offset), (A, _) in zip(reversed(lin.saved), reversed(self.layers),
                                               strict=True):
            delta = adjoint[:, offset:offset + P.shape[1]]  # adjoint of s_l: (B, w)
            H += P.transpose(0, 2, 1) @ ((delta * d2)[..., None] * P)  # P^T diag(.) P
            adjoint = adjoint[:, :offset] + (delta * d1) @ A  # through pre_l to earlier acts
        return H


@dataclass(frozen=True)
class Linearization:
    """An :class:`.AffineNet` at a batch of inputs.

    Attributes:
        value: y (B, n_out).
        jacobian: dy/dx (B, n_out, n_in).
        saved: per layer, (d pre/dx, act', act'', offset of the layer's input), for Hessians.
    """

    value: np.ndarray
    jacobian: np.ndarray
    saved: tuple

