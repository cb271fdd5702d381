"""Extended dynamic mode decomposition with control (EDMDc).

Williams, Kevrekidis & Rowley (2015), "A data-driven approximation of the Koopman operator:
extending dynamic mode decomposition"; Proctor, Brunton & Kutz (2016/2018) for the control
input; Korda & Mezic (2018), "Linear predictors for nonlinear dynamical systems", for the lifted
linear predictor used here. The state at time k is a delay embedding d_k of the observation
history, lifted by a dictionary to z_k = psi(d_k); a ridge regression over all observed pairs
gives the linear model ::

    z_{k+1} = A z_k + B u_k,        y_k = C z_k,

and a prediction lifts the last history once and runs the linear model forward.

With ``relift=True`` the predicted observation is instead fed back into the delay embedding and
lifted again at every step (pykoop's ``relift_state``, the "local error" of Mamakoukas et al.):
the same fitted matrices, but a nonlinear one-step predictor (a polynomial NARX model when the
dictionary is polynomial), no longer a linear Koopman model, so not usable for linear MPC.
"""

from __future__ import annotations

import copy

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ekm_lite._checks import check_predict_inputs
from ekm_lite.baselines.dictionaries import Dictionary, Identity, TimeDelay
from ekm_lite.data import TrajectorySet


class EDMDc:
    """EDMD with control: a linear model on dictionary features of a delay embedding.

    Args:
        observables: dictionary applied to the delay rows (default: the rows themselves).
        delay: how the history becomes one row (default: one delay, with past controls).
        alpha: ridge penalty on the Koopman matrix (the estimator of pykoop's ``Edmd``:
            minimize ||Z' - [A B][Z; U]||^2 + alpha ||[A B]||^2).
        relift: the default prediction mode (see the module docstring).

    Example:
        >>> from ekm_lite.systems import DoubleWell
        >>> from ekm_lite.baselines import EDMDc, Identity, Polynomial, TimeDelay
        >>> data = DoubleWell().dataset(n_steps=2_000, n_chains=2, cache=False, progress=False)
        >>> model = EDMDc(Identity() + Polynomial(3), TimeDelay(2)).fit(data)
        >>> model.history, model.outputs
        (2, ('x',))
    """

    def __init__(self, observables: Dictionary | None = None, delay: TimeDelay | None = None,
                 alpha: float = 0.0, relift: bool = False):
        if alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {alpha}")
        self.observables = Identity() if observables is None else observables
        self.delay = TimeDelay(1) if delay is None else delay
        self.alpha, self.relift = alpha, relift
        self.A = self.B = self.C = None

    def with_relift(self, relift: bool = True) -> EDMDc:
        """The same fitted model with another default prediction mode (matrices are shared)."""
        other = copy.copy(self)
        other.relift = relift
        return other

    # ------------------------------------------------------------------ fitting
    @property
    def history(self) -> int:
        """T of the predict convention."""
        return self.delay.history

    def _rows(self, data: TrajectorySet) -> np.ndarray:
        """Delay rows d_t for t = T..L of every trajectory: (C, L-T+1, m)."""
        T = self.history
        y = sliding_window_view(data.y, T + 1, axis=1)  # (C, L-T+1, n_y, T+1)
        c, w, n_u = y.shape[0], y.shape[1], data.u.shape[-1]
        if T:
            u = sliding_window_view(data.u, T, axis=1)[:, :w]  # (C, L-T+1, n_u, T)
            u_hist = np.moveaxis(u, -1, -2).reshape(c * w, T, n_u)
        else:
            u_hist = np.zeros((c * w, 0, n_u))
        y_hist = np.moveaxis(y, -1, -2).reshape(c * w, T + 1, -1)
        return self.delay.embed(y_hist, u_hist).reshape(c, w, -1)

    def fit(self, data: TrajectorySet, n_outputs: int = 1) -> EDMDc:
        """Fit A, B (ridge) and C (least squares) on every consecutive pair in ``data``.

        Args:
            data: trajectories; the first ``n_outputs`` head columns are the predicted outputs.
            n_outputs: how many head columns to predict.
        """
        T = self.history
        if data.u.shape[1] <= T + 1:
            raise ValueError(f"trajectories of {data.u.shape[1]} steps are too short for T={T}")
        rows = self._rows(data)  # (C, L-T+1, m)
        self.observables.fit(rows.reshape(-1, rows.shape[-1]))
        Z = self.observables.transform(rows.reshape(-1, rows.shape[-1])).reshape(
            rows.shape[0], rows.shape[1], -1)  # (C, L-T+1, n_z)
        n_z = Z.shape[-1]
        X, Y = Z[:, :-1].reshape(-1, n_z), Z[:, 1:].reshape(-1, n_z)
        U = data.u[:, T:].reshape(-1, data.u.shape[-1])  # u_t for t = T..L-1
        W = np.concatenate([X, U], 1)  # (N, n_z + n_u)
        gram = W.T @ W + self.alpha * np.eye(W.shape[1])
        K = np.linalg.lstsq(gram, W.T @ Y, rcond=None)[0].T  # (n_z, n_z + n_u)
        self.A, self.B = K[:, :n_z], K[:, n_z:]
        H = data.head[:, T:, :n_outputs].reshape(-1, n_outputs)  # outputs at t = T..L
        self.C = np.linalg.lstsq(Z.reshape(-1, n_z), H, rcond=None)[0].T  # (n_out, n_z)
        self.n_y, self.n_u = data.y.shape[-1], data.u.shape[-1]
        self.outputs = tuple(data.head_names[:n_outputs])
        return self

    # ------------------------------------------------------------------ prediction
    def lift(self, y_hist, u_hist) -> np.ndarray:
        """Lifted state z_T of each window: (B, T+1, n_y), (B, T, n_u) -> (B, n_z)."""
        return self.observables.transform(self.delay.embed(y_hist, u_hist))

    def simulate(self, y_hist, u_hist, u_future, relift: bool | None = None) -> np.ndarray:
        """Lifted trajectory z_T, z_{T+1}, ..., z_{T+n}: (B, n + 1, n_z).

        Args:
            relift: re-lift the predicted observation at every step; None uses ``self.relift``.
        """
        self._require_fit()
        relift = self.relift if relift is None else relift
        y_hist, u_hist, u_future = check_predict_inputs(
            y_hist, u_hist, u_future, self.history, self.n_y, self.n_u)
        z = self.lift(y_hist, u_hist)
        out = [z]
        for k in range(u_future.shape[1]):
            z = z @ self.A.T + u_future[:, k] @ self.B.T
            if relift:
                if self.C.shape[0] != self.n_y:
                    raise ValueError("relift needs the outputs to be the observations")
                y_hist = np.concatenate([y_hist[:, 1:], (z @ self.C.T)[:, None]], 1)
                if self.history:
                    u_hist = np.concatenate([u_hist[:, 1:], u_future[:, k : k + 1]], 1)
                z = self.lift(y_hist, u_hist)
            out.append(z)
        return np.stack(out, 1)

    def predict(self, y_hist, u_hist, u_future, relift: bool | None = None) -> np.ndarray:
        """Predicted outputs at steps T+1..T+n: (B, n, n_out), float64."""
        return self.simulate(y_hist, u_hist, u_future, relift)[:, 1:] @ self.C.T

    def _require_fit(self):
        if self.A is None:
            raise ValueError("EDMDc must be fit before predicting")

    def __repr__(self):
        mode = ", relift=True" if self.relift else ""
        return f"EDMDc({self.observables!r}, {self.delay!r}, alpha={self.alpha}{mode})"
