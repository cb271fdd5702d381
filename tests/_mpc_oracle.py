"""Independent formulations of the MPC programs, for the tests only.

The library keeps one back end per program: the ICNN controllers hand a numpy program with
closed-form derivatives to IPOPT (``ekm_lite.mpc._nlp``), and the Koopman QP is condensed and
solved by OSQP (``ekm_lite.mpc._koopman_qp``). These oracles state the same programs another
way, from the torch modules and the model's buffers directly, without the library's network
graphs, its output map, its control scaling or its tracking-cost residual map:

* :func:`casadi_program`: the ICNN and the decoder written into CasADi, the cost written out
  term by term; CasADi's automatic derivatives then give IPOPT an independent reference;
* :func:`koopman_qp`: the Koopman QP with the lifted states as variables (not condensed) and the
  dynamics as equality constraints, in cvxpy, solved by Clarabel.
"""

import casadi as ca
import cvxpy as cp
import numpy as np


def _f64(t) -> np.ndarray:
    return t.detach().double().cpu().numpy()


def icnn_casadi(icnn, x):
    """An :class:`~ekm_lite.nets.ICNN` as a CasADi expression of a column ``x`` (n_in, 1)."""
    if icnn.activation == "softplus":
        def act(s):
            return ca.fmax(s, 0) + ca.log1p(ca.exp(-ca.fabs(s)))  # overflow-free softplus
    else:
        def act(s):
            return ca.fmax(s, 0)
    hidden = [act(ca.mtimes(ca.DM(_f64(icnn.W[0].weight)), x) + _f64(icnn.W[0].bias))]
    for layer, raw in zip(icnn.W[1:], icnn.U, strict=True):
        mix = ca.mtimes(ca.DM(_f64(icnn.positive(raw))), ca.vertcat(*hidden))
        hidden.append(act(mix + ca.mtimes(ca.DM(_f64(layer.weight)), x) + _f64(layer.bias)))
    return (ca.mtimes(ca.DM(_f64(icnn.positive(icnn.U_out))), ca.vertcat(*hidden))
            + ca.mtimes(ca.DM(_f64(icnn.W_out.weight)), x) + _f64(icnn.W_out.bias))


def mlp_casadi(net, x):
    """A :class:`~ekm_lite.nets.ResidualMLP` (SiLU residual layers) of a column ``x``."""
    h = ca.mtimes(ca.DM(_f64(net.inp.weight)), x) + _f64(net.inp.bias)
    for layer in net.layers:
        s = ca.mtimes(ca.DM(_f64(layer.weight)), h) + _f64(layer.bias)
        h = h + s / (1 + ca.exp(-s))
    return ca.mtimes(ca.DM(_f64(net.out.weight)), h) + _f64(net.out.bias)


def _head(model, name, z):
    """A head quantity of lifted states z (n_z, ...) in physical units (affine in z)."""
    i = model.config.head.index(name)
    return z[i, :] * float(model.head_scale[i]) + float(model.head_mean[i])


def _physical(model, u_n):
    """Normalized controls -> physical: the inverse of the box map [low, high] -> [-1, 1]."""
    low, high = (float(t[0]) for t in (model.u_low, model.u_high))
    return low + (u_n + 1) * (high - low) / 2


def _normalized(model, u):
    low, high = (float(t[0]) for t in (model.u_low, model.u_high))
    return (2 * u - high - low) / (high - low)


def _cost(ctrl, x_now, X, V_or_none, U):
    """q_x sum (x_k - target)^2 + q_v sum v_k^2 + r_u sum u_k^2, written out."""
    cost = ctrl.cost
    if ctrl.velocity == "head":
        vel = V_or_none
    else:
        vel = (X - ca.horzcat(x_now, X[:, :-1])) / cost.dt
    return (cost.q_x * ca.sumsqr(X - cost.target) + cost.q_v * ca.sumsqr(vel)
            + cost.r_u * ca.sumsqr(U))


def casadi_program(ctrl) -> tuple[dict, ca.Function]:
    """The program of a convex or extended controller and its physical forces.

    Returns:
        nlpsol's {x, p, f, g}: w = [z_1 .. z_N, v_0 .. v_{N-1}] (the library's order),
        p = z_0, the constraints [z_{k+1} - g(z_k, v_k); u_k (extended)]; and a Function
        (w, z_0) -> the forces u_0..u_{N-1} (n_u, N).
    """
    model, N = ctrl.model, ctrl.horizon
    n_z, n_u = model.config.n_z, model.config.n_u
    z, v = ca.SX.sym("z", n_z), ca.SX.sym("v", n_u)
    g = ca.Function("g", [z, v], [icnn_casadi(model.dynamics.icnn, ca.vertcat(z, v))])
    w, z0 = ca.MX.sym("w", N * (n_z + n_u)), ca.MX.sym("z0", n_z)
    Z = ca.reshape(w[: N * n_z], n_z, N)  # column-major: column k is z_{k+1}
    V = ca.reshape(w[N * n_z:], n_u, N)
    Z_prev = ca.horzcat(z0, Z[:, :-1])
    constraints = [ca.vec(Z - g.map(N)(Z_prev, V))]
    U_n = V
    if model.kind == "extended":
        dec = ca.Function("dec", [z, v], [v + mlp_casadi(model.control_map.decoder,
                                                         ca.vertcat(z, v))])
        U_n = dec.map(N)(Z_prev, V)
    U = _physical(model, U_n)
    if model.kind == "extended":
        constraints.append(ca.vec(U))
    X = _head(model, "x", Z)
    vel = _head(model, "v", Z) if ctrl.velocity == "head" else None
    objective = _cost(ctrl, _head(model, "x", z0), X, vel, U)
    return ({"x": w, "p": z0, "f": objective, "g": ca.vertcat(*constraints)},
            ca.Function("forces", [w, z0], [U]))


def koopman_qp(ctrl, z0: np.ndarray) -> np.ndarray:
    """The Koopman controller's plan (N,) from lifted state z0, uncondensed, by Clarabel."""
    model, N, cost = ctrl.model, ctrl.horizon, ctrl.cost
    A, B, b = (_f64(t) for t in (model.A.weight, model.B.weight, model.B.bias))
    n_z = A.shape[0]
    Z, u = cp.Variable((N + 1, n_z)), cp.Variable(N)
    dynamics = [Z[0] == z0] + [
        Z[k + 1] == A @ Z[k] + B[:, 0] * _normalized(model, u[k]) + b for k in range(N)]
    i_x = model.config.head.index("x")
    x = Z[:, i_x] * float(model.head_scale[i_x]) + float(model.head_mean[i_x])  # (N + 1,)
    if ctrl.velocity == "head":
        i_v = model.config.head.index("v")
        vel = Z[1:, i_v] * float(model.head_scale[i_v]) + float(model.head_mean[i_v])
    else:
        vel = (x[1:] - x[:-1]) / cost.dt
    objective = (cost.q_x * cp.sum_squares(x[1:] - cost.target) + cost.q_v * cp.sum_squares(vel)
                 + cost.r_u * cp.sum_squares(u))
    problem = cp.Problem(cp.Minimize(objective), dynamics + [cp.abs(u) <= ctrl.c_max])
    problem.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert problem.status == "optimal", problem.status
    return np.asarray(u.value)
