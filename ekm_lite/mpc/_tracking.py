"""The tracking cost every controller and the closed loop charge, written once.

Over a horizon of N steps, with predicted positions x_1..x_N (each (n,)), velocities v_1..v_N
and forces u_0..u_{N-1}, ::

    J = sum_{k=1..N} [q_x |x_k - target|^2 + q_v |v_k|^2] + sum_{k=0..N-1} r_u |u_k|^2 .

A controller reads the velocity from one of two sources: the model's own velocity output
(``velocity="head"``: the predicted outputs are y_k = (x_k, v_k)) or the difference of
consecutive predicted positions (``velocity="difference"``: y_k = x_k and
v_k = (x_k - x_{k-1}) / dt, with x_0 the position now). Either way the state part of J is a sum
of squares of residuals affine in the stacked outputs Y = (y_1, .., y_N)::

    r = P vec(Y) + base + D x_0,        J_state = |r|^2 ,

so the QP, the numpy program handed to IPOPT, the CasADi graph of the NMPC reference and the
cvxpy programs of the CCP all build it from the same (P, base, D):
:meth:`TrackingCost.residual_map`. A task's closed-loop cost is this cost on the true states
(``Task.cost``); a controller plans with it (``Controller.cost``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Q_X, Q_V, R_U = 1.0, 0.1, 0.01  # the tasks' weights: position, velocity, force

VELOCITIES = ("head", "difference")


@dataclass(frozen=True)
class TrackingCost:
    """Bring positions to ``target`` at rest: ``q_x |x - target|^2 + q_v |v|^2 + r_u |u|^2``
    per step.

    Attributes:
        target: the target position, a float or (n,) for n positions.
        velocity: "head" (outputs y_k = (x_k, v_k)) or "difference" (y_k = x_k; velocities
            are differences of consecutive positions over ``dt``).
        dt: the system's timestep (used by ``velocity="difference"``).
        q_x, q_v: the weights of positions and velocities, floats or (n,) per coordinate.
        r_u: the weight of the forces.

    Example:
        >>> cost = TrackingCost(target=1.0)
        >>> P, base, D = cost.residual_map(horizon=2)
        >>> Y = np.array([[0.0, 0.5], [1.0, 0.0]])   # (x, v) at steps 1 and 2
        >>> r = P @ Y.ravel() + base                 # residuals of x_1, x_2, v_1, v_2
        >>> round(float(r @ r), 6)                   # (0 - 1)^2 + 0.1 * 0.5^2
        1.025
    """

    target: float | tuple = 1.0
    velocity: str = "head"
    dt: float = 0.1
    q_x: float | tuple = Q_X
    q_v: float | tuple = Q_V
    r_u: float = R_U

    def __post_init__(self):
        if self.velocity not in VELOCITIES:
            raise ValueError(f"velocity must be one of {VELOCITIES}, got {self.velocity!r}")
        if not (self.dt > 0 and min(np.min(self.q_x), np.min(self.q_v), self.r_u) >= 0):
            raise ValueError(f"need dt > 0 and non-negative weights, got dt={self.dt}, "
                             f"q_x={self.q_x}, q_v={self.q_v}, r_u={self.r_u}")
        target = np.atleast_1d(np.asarray(self.target, dtype=float))
        if target.ndim != 1 or not np.all(np.isfinite(target)):
            raise ValueError(f"target must be a finite float or (n,) array, got {self.target}")
        for name in ("q_x", "q_v"):
            if np.ndim(getattr(self, name)) > 1 or np.size(getattr(self, name)) not in (
                    1, target.shape[0]):
                raise ValueError(f"{name} must be a float or one weight per position "
                                 f"({target.shape[0]}), got {getattr(self, name)}")

    @property
    def positions(self) -> np.ndarray:
        """The target as an (n,) array."""
        return np.atleast_1d(np.asarray(self.target, dtype=float))

    @property
    def n_outputs(self) -> int:
        """The number of outputs per step the cost reads (2 n with the head's velocity, else n)."""
        n = self.positions.shape[0]
        return 2 * n if self.velocity == "head" else n

    def residual_map(self, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P, base, D): the state residuals are ``r = P vec(Y) + base + D x_0``.

        Args:
            horizon: N.

        Returns:
            P (2 N n, N p) on the row-major stacked outputs Y (N, p), p = :attr:`n_outputs`;
            base (2 N n,); D (2 N n, n) on the position now (zero unless
            ``velocity="difference"``). Rows: the N position residuals, then the N velocity
            residuals, n each.
        """
        N, target = int(horizon), self.positions
        n, p = target.shape[0], self.n_outputs
        sx = np.diag(np.sqrt(np.broadcast_to(np.asarray(self.q_x, float), (n,))))
        sv = np.diag(np.sqrt(np.broadcast_to(np.asarray(self.q_v, float), (n,))))
        P = np.zeros((2, N, n, N, p))  # (position / velocity, step, coordinate) x (step, output)
        D = np.zeros((2, N, n, n))
        for k in range(N):
            P[0, k, :, k, :n] = sx
            if self.velocity == "head":
                P[1, k, :, k, n:] = sv
            else:  # v_k = (x_k - x_{k-1}) / dt, x_0 the position now
                P[1, k, :, k, :] = sv / self.dt
                if k:
                    P[1, k, :, k - 1, :] = -sv / self.dt
                else:
                    D[1, 0] = -sv / self.dt
        base = np.zeros((2, N, n))
        base[0] = -sx @ target
        return P.reshape(2 * N * n, N * p), base.ravel(), D.reshape(2 * N * n, n)

    def residuals(self, Y: np.ndarray, x_now: np.ndarray | float | None = None) -> np.ndarray:
        """The state residuals r (2 N n,) of predicted outputs Y (N, p), in numpy."""
        Y = np.asarray(Y, dtype=float)
        P, base, D = self.residual_map(Y.shape[0])
        r = P @ Y.ravel() + base
        if self.velocity == "difference":
            if x_now is None:
                raise ValueError("velocity='difference' needs the position now, x_now")
            r = r + D @ np.atleast_1d(np.asarray(x_now, dtype=float))
        return r

    def stage(self, Y: np.ndarray, forces: np.ndarray, x_now=None) -> np.ndarray:
        """(N,) the cost of each step k = 0..N-1: ``r_u |u_k|^2`` plus the state cost at k + 1.

        Args:
            Y: (N, p) outputs at steps 1..N.
            forces: (N,) or (N, n_u) forces at steps 0..N-1.
            x_now: the position at step 0 (``velocity="difference"`` only).
        """
        N = np.asarray(Y).shape[0]
        r = self.residuals(Y, x_now).reshape(2, N, -1)
        u = np.asarray(forces, dtype=float).reshape(N, -1)
        return (r**2).sum(axis=(0, 2)) + self.r_u * (u**2).sum(1)
