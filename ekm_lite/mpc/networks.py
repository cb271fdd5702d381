"""Trained torch networks written into optimization modelling languages.

``icnn_cvxpy`` writes an :class:`~ekm_lite.nets.ICNN` as a cvxpy expression that is convex by
DCP rules (softplus -> ``cp.logistic``, ReLU -> ``cp.pos``, non-negative weights times convex
terms), so ``z_next >= icnn_cvxpy(icnn, x)`` is a valid convex constraint. ``icnn_casadi`` and
``mlp_casadi`` write the ICNN and a :class:`~ekm_lite.nets.ResidualMLP` (the control map's
encoder and decoder) as CasADi expressions for IPOPT. All weights are taken in float64.
"""

from __future__ import annotations

import numpy as np

from ekm_lite.mpc.base import casadi, cvxpy
from ekm_lite.nets.icnn import ICNN
from ekm_lite.nets.mlp import ResidualMLP


def float64(t) -> np.ndarray:
    """A torch tensor (or parameter) as a float64 numpy array, detached."""
    return t.detach().double().cpu().numpy()


def icnn_weights(icnn: ICNN) -> dict:
    """The ICNN's weights as float64 arrays, the hidden-to-hidden ones made non-negative."""
    return {
        "W": [(float64(layer.weight), float64(layer.bias)) for layer in icnn.W],
        "U": [float64(icnn.positive(raw)) for raw in icnn.U],
        "U_out": float64(icnn.positive(icnn.U_out)),
        "W_out": (float64(icnn.W_out.weight), float64(icnn.W_out.bias)),
        "activation": icnn.activation,
    }


def icnn_cvxpy(weights: dict, x):
    """The ICNN as a DCP-convex cvxpy expression of an affine expression ``x`` (n_in,).

    Example:
        >>> import cvxpy as cp, torch
        >>> w = icnn_weights(ICNN(3, 2, width=4))
        >>> x = cp.Variable(3)
        >>> icnn_cvxpy(w, x).is_convex()
        True
    """
    cp = cvxpy()
    act = cp.logistic if weights["activation"] == "softplus" else cp.pos
    (W0, b0), *rest = weights["W"]
    hidden = [act(W0 @ x + b0)]
    for U, (W, b) in zip(weights["U"], rest, strict=True):
        width = hidden[0].shape[0]
        mix = sum(U[:, j * width:(j + 1) * width] @ h for j, h in enumerate(hidden))
        hidden.append(act(mix + W @ x + b))
    width = hidden[0].shape[0]
    W_out, b_out = weights["W_out"]
    U_out = weights["U_out"]
    return sum(U_out[:, j * width:(j + 1) * width] @ h for j, h in enumerate(hidden)) + (
        W_out @ x + b_out)


def icnn_casadi(weights: dict, x):
    """The ICNN as a CasADi expression of a column ``x`` (n_in, 1), SX or MX."""
    ca = casadi()
    if weights["activation"] == "softplus":  # overflow-free softplus
        def act(s):
            return ca.fmax(s, 0) + ca.log1p(ca.exp(-ca.fabs(s)))
    else:
        def act(s):
            return ca.fmax(s, 0)
    (W0, b0), *rest = weights["W"]
    hidden = [act(ca.mtimes(ca.DM(W0), x) + b0)]
    for U, (W, b) in zip(weights["U"], rest, strict=True):
        hidden.append(act(ca.mtimes(ca.DM(U), ca.vertcat(*hidden)) + ca.mtimes(ca.DM(W), x)
                          + b))
    W_out, b_out = weights["W_out"]
    return (ca.mtimes(ca.DM(weights["U_out"]), ca.vertcat(*hidden))
            + ca.mtimes(ca.DM(W_out), x) + b_out)


def mlp_casadi(net: ResidualMLP, x):
    """A ResidualMLP (SiLU residual layers) as a CasADi expression of a column ``x``."""
    ca = casadi()
    h = ca.mtimes(ca.DM(float64(net.inp.weight)), x) + float64(net.inp.bias)
    for layer in net.layers:
        s = ca.mtimes(ca.DM(float64(layer.weight)), h) + float64(layer.bias)
        h = h + s / (1 + ca.exp(-s))  # SiLU
    return ca.mtimes(ca.DM(float64(net.out.weight)), h) + float64(net.out.bias)
