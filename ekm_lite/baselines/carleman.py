"""Carleman linearization: the Koopman idea with monomials as the lifting.

Kowalski & Steeb (1991), "Nonlinear Dynamical Systems and Carleman Linearization". For a
polynomial vector field dx/dt = f(x) + u g(x), every monomial m_a(x) = prod_i x_i^a_i obeys ::

    d m_a / dt = sum_i a_i x^(a - e_i) (f_i(x) + u g_i(x)),

again a sum of monomials, some of higher degree. Keeping all monomials of total degree <= order
(the constant 1 included) and dropping the rest gives a finite bilinear system
dz/dt = (A + u N) z. With u held over a step of dt, the exact step of that truncated system is
z_{k+1} = expm((A + u_k N) dt) z_k. The truncation is the only approximation: the higher the
order, the longer the truncated system follows the true field (until it is itself unstable).
"""

from __future__ import annotations

from itertools import product

import numpy as np
import torch

from ekm_lite._checks import check_predict_inputs
from ekm_lite.systems.double_well import DoubleWell

# a polynomial as its monomials' coefficients: exponent tuple -> coefficient (the dictionary
# class ekm_lite.baselines.Polynomial is another thing: a lifting for EDMD)
Coefficients = dict[tuple[int, ...], float]


def _monomial_exponents(n_states: int, order: int) -> list[tuple[int, ...]]:
    """All exponent tuples of total degree 0..order, sorted by degree (the constant first)."""
    exps = [e for e in product(range(order + 1), repeat=n_states) if sum(e) <= order]
    return sorted(exps, key=lambda e: (sum(e), tuple(-a for a in e)))


def _carleman_matrices(drift: list[Coefficients], control: list[Coefficients], order: int):
    """Truncated Carleman generators A, N for dx_i/dt = drift_i(x) + u control_i(x).

    Args:
        drift, control: one polynomial per state, each as its coefficients (exponent tuple ->
            coefficient: ``{(3, 0): -4.0}`` is -4 x_0^3).
        order: the largest total degree of the monomials kept.

    Returns:
        The tuple ``(exponents, A, N)``, the monomial basis and two (m, m) arrays such that
        d/dt monomials(x) ~= (A + u N) monomials(x).
    """
    n = len(drift)
    exps = _monomial_exponents(n, order)
    index = {e: k for k, e in enumerate(exps)}
    A, N = np.zeros((len(exps), len(exps))), np.zeros((len(exps), len(exps)))
    for row, a in enumerate(exps):
        for i in range(n):
            if a[i] == 0:
                continue
            base = tuple(a[j] - (j == i) for j in range(n))  # a - e_i
            for matrix, field in ((A, drift[i]), (N, control[i])):
                for b, coef in field.items():
                    target = tuple(p + q for p, q in zip(base, b, strict=True))
                    if target in index:  # terms beyond the order are truncated
                        matrix[row, index[target]] += a[i] * coef
    return exps, A, N


class CarlemanDoubleWell:
    """Carleman linearization of the damped, forced double well, truncated at ``order``.

    The field is dx/dt = v, dv/dt = 4x - 4x^3 - gamma v + u, with gamma the damping rate the
    discrete scheme implies (:attr:`.DoubleWell.damping_rate`). Carleman is model based: it
    knows the field, so it starts from the state recovered exactly from the history
    (:meth:`.DoubleWell.recover_state`), and its error is the truncation's alone (plus the small
    gap between the continuous field and the paper's Euler scheme).

    Example:
        >>> import numpy as np
        >>> model = CarlemanDoubleWell(order=3)
        >>> model.history   # the velocity is recovered from the last two positions
        1
        >>> model.predict(-np.ones((1, 2, 1)), np.zeros((1, 1, 1)), np.zeros((1, 5, 1))).shape
        (1, 5, 1)
    """

    outputs = ("x",)

    def __init__(self, order: int = 3, system: DoubleWell | None = None, history: int = 1):
        if order < 1:
            raise ValueError(f"order must be >= 1, got {order}")
        if history < 1:
            raise ValueError(f"history must be >= 1 to recover the velocity, got {history}")
        self.order, self.history = order, history
        self.system = DoubleWell() if system is None else system
        g = self.system.damping_rate
        drift = [{(0, 1): 1.0}, {(1, 0): 4.0, (3, 0): -4.0, (0, 1): -g}]
        control = [{}, {(0, 0): 1.0}]
        self.exponents, self.A, self.N = _carleman_matrices(drift, control, order)
        self._x = self.exponents.index((1, 0))

    def lift(self, state: np.ndarray) -> np.ndarray:
        """Monomials of the state: (B, 2) -> (B, m)."""
        return np.stack([state[:, 0] ** a * state[:, 1] ** b for a, b in self.exponents], 1)

    def simulate(self, state0: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Lifted trajectory of the truncated system: (B, 2), (B, n, 1) -> (B, n + 1, m)."""
        z = torch.as_tensor(self.lift(state0))[..., None]  # (B, m, 1)
        A, N = torch.as_tensor(self.A), torch.as_tensor(self.N)
        u = torch.as_tensor(controls[..., 0])  # (B, n)
        out = [z[..., 0]]
        dt = self.system.dt
        with np.errstate(all="ignore"):
            for k in range(u.shape[1]):
                step = torch.linalg.matrix_exp((A + u[:, k, None, None] * N) * dt)  # (B, m, m)
                z = step @ z
                out.append(z[..., 0])
        return torch.stack(out, 1).numpy()

    def predict(self, y_hist, u_hist, u_future) -> np.ndarray:
        """Positions at steps T+1..T+n: (B, n, 1) float64 (inf/NaN once the truncation blows up)."""
        y_hist, u_hist, u_future = check_predict_inputs(
            y_hist, u_hist, u_future, self.history, 1, 1)
        state = self.system.recover_state(y_hist, u_hist)
        return self.simulate(state, u_future)[:, 1:, self._x, None]

    def __repr__(self):
        return f"CarlemanDoubleWell(order={self.order}, monomials={len(self.exponents)})"
