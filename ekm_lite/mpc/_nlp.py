"""The MPC program over lifted states, in numpy, for IPOPT (internal to ekm_lite.mpc).

Variables w = [z_1 .. z_N, v_0 .. v_{N-1}] (lifted states, transformed controls), parameter
z_0. With x_k = (z_k, v_k) the input of step k, ::

    minimize    |S w + s(z_0)|^2  +  r_u sum_k |u_k|^2
    subject to  z_{k+1} - g(x_k) = 0                          (the ICNN step)
                -c_max <= u_k = (h^{-1}(x_k) - c) / a <= c_max  (extended models only)

where the first term is the state part of the tracking cost (``ekm_lite.mpc._tracking``; its
residuals are affine in the outputs C z_k + d, so in w, for both velocity sources) and u_k the
physical force (for a Convex Koopman model simply (v_k - c) / a, a box on v). Every nonlinear
term touches one x_k, so the constraint Jacobian and the Lagrangian's Hessian are made of
per-step blocks, computed for the whole horizon at once by ``AffineNet``
(``ekm_lite.mpc._derivatives``), plus the constant Hessian of the state cost.
:func:`ipopt_solver` hands the program to CasADi's IPOPT interface through callbacks.
"""

from __future__ import annotations

import functools

import numpy as np

from ekm_lite.mpc._controller import casadi
from ekm_lite.mpc._derivatives import AffineNet
from ekm_lite.mpc._tracking import TrackingCost


class LiftedProgram:
    """Cost, constraints and their derivatives of one MPC step, in numpy float64.

    Args:
        g: the ICNN step (z, v) -> z'.
        decoder: the control map's decoder network (u_n = v + decoder(z, v)), or None for a
            Convex Koopman model (u_n = v).
        horizon: N.
        C, d: rows of the lifted state giving the outputs the cost reads (see
            :func:`~ekm_lite.mpc._controller.output_map`).
        cost: the tracking cost.
        scale: (a, c) with normalized control ``model.normalize_u(u) = a u + c``.
    """

    def __init__(self, g: AffineNet, decoder: AffineNet | None, horizon: int, C: np.ndarray,
                 d: np.ndarray, cost: TrackingCost, scale: tuple):
        self.g, self.decoder, self.N = g, decoder, horizon
        N, n_z = horizon, C.shape[1]
        n_u = g.layers[0][0].shape[1] - n_z
        self.n_z, self.n_u, self.n_x = n_z, n_u, n_z + n_u
        self.n_w = N * self.n_x
        self.n_g = N * n_z + (N * n_u if decoder is not None else 0)
        self.a, self.c = (np.asarray(t, float) for t in scale)
        self.r_u = cost.r_u
        # the state residuals P vec(Y) + base + D x_0 with Y_k = C z_k + d: S w + s(z_0)
        P, base, D = cost.residual_map(N)
        self._S = np.zeros((P.shape[0], self.n_w))
        self._S[:, : N * n_z] = P @ np.kron(np.eye(N), C)
        n_pos = D.shape[1]  # the position now, x_0 = C z_0 + d, enters through D
        self._s_const = base + P @ np.tile(d, N) + D @ d[:n_pos]
        self._s_z0 = D @ C[:n_pos]
        self._C, self._d = C, d
        z_cols = np.arange(N * n_z).reshape(N, n_z)  # columns of z_1..z_N
        # columns of x_k = (z_k, v_k) in w; z_0 is the parameter (-1)
        v_cols = N * n_z + np.arange(N * n_u).reshape(N, n_u)
        self._block_cols = np.hstack([np.vstack([np.full(n_z, -1), z_cols[:-1]]), v_cols])
        self._select_v = np.hstack([np.zeros((n_u, n_z)), np.eye(n_u)])  # x_k -> v_k
        self._jacobian_pattern()
        self._hessian_pattern()
        self._cache_key, self._cache = None, None
        self.z0 = np.zeros(n_z)  # the current lifted state (read by :func:`ipopt_solver`)

    # ---- evaluation -----------------------------------------------------------------------
    def split(self, w: np.ndarray, z0: np.ndarray):
        """Lifted states (N, n_z) and step inputs x_k (N, n_x) of a variable vector w."""
        N, n_z, n_u = self.N, self.n_z, self.n_u
        Z = w[: N * n_z].reshape(N, n_z)
        V = w[N * n_z:].reshape(N, n_u)
        return Z, np.hstack([np.vstack([z0[None], Z[:-1]]), V])

    def _at(self, w: np.ndarray, z0: np.ndarray) -> dict:
        """Values at w (cached: IPOPT asks for f, g and derivatives at the same point)."""
        key = (w.tobytes(), z0.tobytes())
        if key != self._cache_key:
            Z, X = self.split(w, z0)
            u_n = X[:, self.n_z:]
            if self.decoder is not None:
                u_n = u_n + self.decoder(X)
            self._cache_key = key
            self._cache = {"Z": Z, "X": X, "g": self.g(X), "U": (u_n - self.c) / self.a,
                           "r": self._S @ w + self._offset(z0)}  # U: forces (N, n_u)
        return self._cache

    def _linearized(self, w: np.ndarray, z0: np.ndarray) -> dict:
        """Values plus the networks' Jacobians at w (cached with the values)."""
        at = self._at(w, z0)
        if "Jg" not in at:
            at["g_lin"] = self.g.linearize(at["X"])
            at["Jg"] = at["g_lin"].jacobian  # (N, n_z, n_x)
            Ju_n = np.broadcast_to(self._select_v, (self.N, self.n_u, self.n_x))
            if self.decoder is not None:
                at["dec_lin"] = self.decoder.linearize(at["X"])
                Ju_n = Ju_n + at["dec_lin"].jacobian
            at["JU"] = Ju_n / self.a[None, :, None]  # (N, n_u, n_x)
        return at

    def _offset(self, z0: np.ndarray) -> np.ndarray:
        return self._s_const + self._s_z0 @ z0

    def cost(self, w: np.ndarray, z0: np.ndarray) -> float:
        at = self._at(w, z0)
        return float(at["r"] @ at["r"] + self.r_u * np.sum(at["U"] ** 2))

    def cost_gradient(self, w: np.ndarray, z0: np.ndarray) -> np.ndarray:
        at = self._linearized(w, z0)
        grad = 2 * self._S.T @ at["r"]
        block = 2 * self.r_u * (at["U"][:, None, :] @ at["JU"])[:, 0]  # (N, n_x)
        valid = self._block_cols >= 0
        grad[self._block_cols[valid]] += block[valid]  # each column appears in one block
        return grad

    def constraints(self, w: np.ndarray, z0: np.ndarray) -> np.ndarray:
        """[z_{k+1} - g(x_k) for each k; u_k for each k (extended)]."""
        at = self._at(w, z0)
        gaps = (at["Z"] - at["g"]).ravel()
        return np.r_[gaps, at["U"].ravel()] if self.decoder is not None else gaps

    def forces(self, w: np.ndarray, z0: np.ndarray) -> np.ndarray:
        """The physical forces (N, n_u) the plan applies."""
        return self._at(w, z0)["U"].copy()

    def positions(self, w: np.ndarray) -> np.ndarray:
        """Predicted positions (N,) at steps 1..N."""
        return w[: self.N * self.n_z].reshape(self.N, self.n_z) @ self._C[0] + self._d[0]

    # ---- sparse derivatives ---------------------------------------------------------------
    def _jacobian_pattern(self) -> None:
        N, n_z, n_u, n_x = self.N, self.n_z, self.n_u, self.n_x
        cols = np.broadcast_to(self._block_cols[:, None, :], (N, n_z, n_x))
        rows = np.broadcast_to((np.arange(N * n_z).reshape(N, n_z))[:, :, None], cols.shape)
        self._jg_mask = cols >= 0  # -dg/dx_k blocks, without the parameter z_0
        r, c = [rows[self._jg_mask]], [cols[self._jg_mask]]
        r.append(np.arange(N * n_z))  # the identity on z_{k+1}
        c.append(np.arange(N * n_z))
        if self.decoder is not None:
            cols_u = np.broadcast_to(self._block_cols[:, None, :], (N, n_u, n_x))
            rows_u = N * n_z + np.broadcast_to(
                np.arange(N * n_u).reshape(N, n_u)[:, :, None], cols_u.shape)
            self._ju_mask = cols_u >= 0
            r.append(rows_u[self._ju_mask])
            c.append(cols_u[self._ju_mask])
        self.jacobian_sparsity, self._jacobian_index = _pattern(
            np.concatenate(r), np.concatenate(c), self.n_g, self.n_w)

    def constraint_jacobian(self, w: np.ndarray, z0: np.ndarray) -> np.ndarray:
        """The Jacobian's nonzeros in the order of ``jacobian_sparsity`` (CSC)."""
        at = self._linearized(w, z0)
        values = [-at["Jg"][self._jg_mask], np.ones(self.N * self.n_z)]
        if self.decoder is not None:
            values.append(at["JU"][self._ju_mask])
        return _accumulate(np.concatenate(values), self._jacobian_index)

    def _hessian_pattern(self) -> None:
        N, n_x = self.N, self.n_x
        rows = np.broadcast_to(self._block_cols[:, :, None], (N, n_x, n_x))
        cols = np.broadcast_to(self._block_cols[:, None, :], (N, n_x, n_x))
        self._h_mask = (rows >= 0) & (cols >= 0) & (rows <= cols)  # upper triangle
        state = 2 * self._S.T @ self._S  # the state cost's constant Hessian
        self._state_rows, self._state_cols = np.nonzero(np.triu(state))
        self._state_values = state[self._state_rows, self._state_cols]
        self.hessian_sparsity, self._hessian_index = _pattern(
            np.r_[rows[self._h_mask], self._state_rows],
            np.r_[cols[self._h_mask], self._state_cols], self.n_w, self.n_w)

    def lagrangian_hessian(self, w: np.ndarray, z0: np.ndarray, sigma: float,
                           lam: np.ndarray) -> np.ndarray:
        """Upper triangle of d^2/dw^2 [sigma f + lam . constraints], nonzeros in CSC order."""
        at = self._linearized(w, z0)
        N, n_z = self.N, self.n_z
        lam_gap = lam[: N * n_z].reshape(N, n_z)
        H = self.g.hessian(at["g_lin"], -lam_gap)  # gaps = z' - g(x)
        JU = at["JU"]
        H = H + 2 * sigma * self.r_u * (JU.transpose(0, 2, 1) @ JU)
        if self.decoder is not None:  # curvature of the force: cost and bound multipliers
            mu = lam[N * n_z:].reshape(N, self.n_u)
            weights = (2 * sigma * self.r_u * at["U"] + mu) / self.a
            H = H + self.decoder.hessian(at["dec_lin"], weights)
        values = np.r_[H[self._h_mask], sigma * self._state_values]
        return _accumulate(values, self._hessian_index)


def _pattern(rows: np.ndarray, cols: np.ndarray, n_rows: int, n_cols: int):
    """CSC pattern (n_rows, n_cols, colind, row) of COO entries, and each entry's slot."""
    keys = cols.astype(np.int64) * n_rows + rows
    unique, index = np.unique(keys, return_inverse=True)  # sorted column-major
    u_cols, u_rows = unique // n_rows, unique % n_rows
    colind = np.r_[0, np.cumsum(np.bincount(u_cols, minlength=n_cols))]
    return (n_rows, n_cols, colind, u_rows), (index, unique.size)


def _accumulate(values: np.ndarray, index: tuple) -> np.ndarray:
    slots, size = index
    return np.bincount(slots, weights=values, minlength=size)


def ipopt_solver(program: LiftedProgram, options: dict):
    """CasADi's IPOPT on the numpy program: f, g and their derivatives as callbacks.

    The lifted state z_0 is read from ``program.z0`` (set it before each solve), not passed as
    an NLP parameter, so CasADi never asks for derivatives with respect to it.

    Returns:
        ``(solver, keep)``: the nlpsol and the callback objects, which must stay alive.
    """
    ca = casadi()
    n_w, n_g = program.n_w, program.n_g

    def sparsity(pattern):
        n_rows, n_cols, colind, rows = pattern
        return ca.Sparsity(n_rows, n_cols, colind.tolist(), rows.tolist())

    J_sp, H_sp = sparsity(program.jacobian_sparsity), sparsity(program.hessian_sparsity)
    dense = ca.Sparsity.dense
    grad_cb = _callback("grad_f", lambda w: [program.cost(w, program.z0),
                                             program.cost_gradient(w, program.z0)],
                        (n_w,), [dense(1, 1), dense(n_w, 1)])
    jac_cb = _callback("jac_g", lambda w: [program.constraints(w, program.z0),
                                           program.constraint_jacobian(w, program.z0)],
                       (n_w,), [dense(n_g, 1), J_sp])
    hess_cb = _callback("hess_lag", lambda w, s, lam: [program.lagrangian_hessian(
        w, program.z0, float(s[0]), lam)], (n_w, 1, n_g), [H_sp])

    def jacobian_of(cb, n_out):  # d(output)/dw, as CasADi asks for it: f(w, out) -> jac
        def make(name, inames, onames, opts):
            w, out = ca.MX.sym("w", n_w), ca.MX.sym("out", n_out)
            jac = cb(w)[1]
            return ca.Function(name, [w, out], [jac.T if n_out == 1 else jac], inames,
                               onames, opts)
        return make

    f_cb = _callback("cost", lambda w: [program.cost(w, program.z0)], (n_w,), [dense(1, 1)],
                     jacobian_of(grad_cb, 1))
    g_cb = _callback("constraints", lambda w: [program.constraints(w, program.z0)], (n_w,),
                     [dense(n_g, 1)], jacobian_of(jac_cb, n_g))
    w, p = ca.MX.sym("w", n_w), ca.MX.sym("p", 0)  # IPOPT's oracles take (x, p)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", n_g)
    opts = {"grad_f": ca.Function("nlp_grad_f", [w, p], grad_cb(w)),
            "jac_g": ca.Function("nlp_jac_g", [w, p], jac_cb(w)),
            "hess_lag": ca.Function("nlp_hess_l", [w, p, lam_f, lam_g],
                                    [hess_cb(w, lam_f, lam_g)]), **options}
    solver = ca.nlpsol("lifted_mpc", "ipopt", {"x": w, "p": p, "f": f_cb(w), "g": g_cb(w)},
                       opts)
    return solver, [f_cb, g_cb, grad_cb, jac_cb, hess_cb]


@functools.cache
def _callback_class():
    ca = casadi()

    class NumpyCallback(ca.Callback):
        """A CasADi function evaluated by a numpy function of dense column inputs."""

        def __init__(self, name, fn, sizes_in, sparsities_out, jacobian=None):
            ca.Callback.__init__(self)
            self._fn, self._in, self._out, self._jacobian = (fn, sizes_in, sparsities_out,
                                                             jacobian)
            self.construct(name, {})

        def get_n_in(self):
            return len(self._in)

        def get_n_out(self):
            return len(self._out)

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(self._in[i], 1)

        def get_sparsity_out(self, i):
            return self._out[i]

        def has_jacobian(self):
            return self._jacobian is not None

        def get_jacobian(self, name, inames, onames, opts):
            return self._jacobian(name, inames, onames, opts)

        def has_eval_buffer(self):
            return True

        def eval_buffer(self, args, results):  # raw nonzero buffers: no DM conversions
            arrays = [np.frombuffer(a, dtype=np.float64) for a in args]
            for buffer, out in zip(results, self._fn(*arrays), strict=True):
                np.frombuffer(buffer, dtype=np.float64)[:] = out
            return 0

    return NumpyCallback


def _callback(name, fn, sizes_in, sparsities_out, jacobian=None):
    return _callback_class()(name, fn, sizes_in, sparsities_out, jacobian)
