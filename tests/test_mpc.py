"""MPC: the closed-loop harness, the reference NMPC, the Koopman QP, the ICNN controllers.

The plans are checked against independent formulations of the same programs
(``tests/_mpc_oracle.py``) and against the optimality conditions of the bounded programs:
the controller clips what it returns, so a bound is only tested on the solver's own plan.
"""

import copy

import numpy as np
import pytest
import torch

ca = pytest.importorskip("casadi")
pytest.importorskip("cvxpy")

import _mpc_oracle as oracle  # noqa: E402
from problems import randomize, tiny_model  # noqa: E402

from ekm_lite.mpc import TASKS, make_controller, run_closed_loop  # noqa: E402
from ekm_lite.mpc._ccp import ConvexPrograms  # noqa: E402
from ekm_lite.mpc._controller import Controller, limit_threads  # noqa: E402
from ekm_lite.mpc._derivatives import AffineNet  # noqa: E402
from ekm_lite.mpc._icnn_mpc import ConvexMPC, ExtendedMPC  # noqa: E402
from ekm_lite.mpc._koopman_qp import LinearMPC  # noqa: E402
from ekm_lite.mpc._tasks import Task  # noqa: E402
from ekm_lite.mpc._tracking import TrackingCost  # noqa: E402
from ekm_lite.systems import DoubleWell  # noqa: E402

IPOPT_QUIET = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"}


class Constant(Controller):
    kind = "constant"

    def __init__(self, u, c_max=1.0, history=2):
        self.u = u
        super().__init__(0.0, c_max, history)

    def solve(self, y_hist, u_hist):
        self.seen = (y_hist.copy(), u_hist.copy())
        return self.u


def test_closed_loop_cost_and_history():
    task = Task("test", target=0.5, c_max=1.0, steps=20)
    ctrl = Constant(0.3)
    result = run_closed_loop(ctrl, task)
    states = DoubleWell().simulate(np.array([[-1.0, 0.0]]), np.full((1, 20, 1), 0.3))[0]
    np.testing.assert_allclose(result.states, states)
    assert result.cost == pytest.approx(task.cost.stage(states[1:], np.full(20, 0.3)).sum())
    expected = np.sum((states[1:, 0] - 0.5) ** 2 + 0.1 * states[1:, 1] ** 2) + 20 * 0.01 * 0.09
    assert result.cost == pytest.approx(expected)
    y_hist, u_hist = ctrl.seen  # the last call: positions x_17..x_19, forces u_17, u_18
    np.testing.assert_allclose(y_hist[:, 0], states[17:20, 0])
    np.testing.assert_allclose(u_hist[:, 0], 0.3)
    assert not result.success and result.arrival is None


def test_closed_loop_rejects_a_force_out_of_bounds():
    class Cheat(Constant):
        def __call__(self, y_hist, u_hist):
            return self.u

    with pytest.raises(ValueError, match=r"force at step 0 must lie in \[-1, 1\]"):
        run_closed_loop(Cheat(2.0), Task("t", 0.0, 1.0, steps=3))
    with pytest.raises(ValueError, match="non-finite force"):
        run_closed_loop(Cheat(np.nan), Task("t", 0.0, 1.0, steps=3))
    assert run_closed_loop(Cheat(1.0), Task("t", 0.0, 1.0, steps=3)).forces.max() == 1.0


def test_controller_checks_its_inputs_and_clips():
    ctrl = Constant(3.0)
    with pytest.raises(ValueError, match=r"y_hist must be \(3, 1\)"):
        ctrl(np.zeros((2, 1)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="NaN"):
        ctrl(np.full((3, 1), np.nan), np.zeros((2, 1)))
    assert ctrl(np.zeros((3, 1)), np.zeros((2, 1))) == 1.0 and ctrl.clipped == 1
    with pytest.raises(ValueError, match="unknown controller kind"):
        make_controller("pid")


def test_nmpc_reaches_the_best_known_cost():
    task = TASKS["A5"]
    result = run_closed_loop(make_controller("nmpc", task.target, task.c_max), task)
    assert result.success
    assert result.cost == pytest.approx(task.best_cost, rel=1e-3)  # 24.76, the offline optimum


def test_linear_qp_matches_riccati_when_no_constraint_is_active():
    from scipy.linalg import solve_discrete_are

    rng = np.random.default_rng(0)
    n, m = 4, 2
    A = rng.normal(size=(n, n))
    A *= 0.95 / np.abs(np.linalg.eigvals(A)).max()
    B = rng.normal(size=(n, m))
    weights, r = np.array([1.0, 0.5, 2.0, 1.0]), 0.1
    P = solve_discrete_are(A, B, np.diag(weights), r * np.eye(m))
    K = np.linalg.solve(r * np.eye(m) + B.T @ P @ B, B.T @ P @ A)
    # the QP charges z_1..z_N with the stage weights, so the cost-to-go P at z_N needs only the
    # terminal matrix P - Q on top: then the first move is the LQR gain's at any horizon
    for horizon in (1, 2, 8):
        cost = TrackingCost(target=(0.0, 0.0), q_x=weights[:2], q_v=weights[2:], r_u=r)
        mpc = LinearMPC(A, B, np.zeros(n), np.eye(n), np.zeros(n), cost,
                        u_max=100.0, horizon=horizon, terminal=P - np.diag(weights))
        for _ in range(3):
            z0 = rng.normal(size=n)
            U = mpc.solve(z0)
            assert np.abs(U).max() < 100  # no bound active
            np.testing.assert_allclose(U[0], -K @ z0, atol=1e-6)


def test_linear_qp_respects_the_bound():
    cost = TrackingCost(target=10.0, velocity="difference", q_v=0.0)
    mpc = LinearMPC(np.eye(1), np.ones((1, 1)), np.zeros(1), np.eye(1), np.zeros(1), cost,
                    u_max=0.5, horizon=6)
    U = mpc.solve(np.zeros(1))
    np.testing.assert_allclose(U[:, 0], 0.5, atol=1e-6)
    np.testing.assert_allclose(mpc.outputs(np.zeros(1), U)[:, 0], 0.5 * np.arange(1, 7),
                               atol=1e-5)


@pytest.fixture
def small():
    """``small(kind)``: a stable untrained double-well model of ``kind`` (the shared tiny
    model at the sizes an MPC test needs, with the double well's control box [-5, 5]; an
    extended model's control map moved off the identity it starts as)."""

    def build(kind):
        extra = {"map_width": 16, "bound_decoder": False} if kind == "extended" else {}
        model = tiny_model(kind, n_y=1, n_u=1, head=("x", "v"), icnn_width=16, lift_width=32,
                           lift_depth=4, u_box=5.0, **extra)
        with torch.no_grad():
            model.dynamics.icnn.W_out.weight.mul_(0.9)  # a stable untrained model
        if kind == "extended":
            randomize(model.control_map, scale=0.05)
        return model

    return build


def _oracle_plan(ctrl, z0, tol=1e-10):
    """IPOPT on the oracle's CasADi program, from the controller's own cold start."""
    nlp, forces = oracle.casadi_program(ctrl)
    solver = ca.nlpsol("oracle", "ipopt", nlp, {**IPOPT_QUIET, "ipopt.tol": tol})
    sol = solver(x0=ctrl._cold_start(z0), p=z0, lbx=ctrl._lbw, ubx=ctrl._ubw, lbg=ctrl._lbg,
                 ubg=ctrl._ubg)
    assert solver.stats()["return_status"] == "Solve_Succeeded"
    return np.asarray(forces(sol["x"], z0)).ravel()


@pytest.mark.parametrize("kind, velocity", [("convex", "head"), ("extended", "head"),
                                            ("extended", "difference")])
def test_numpy_program_gives_the_plans_of_an_independent_casadi_program(kind, velocity, small):
    ctrl = make_controller(kind, 1.0, 1.0, model=small(kind), horizon=12, velocity=velocity,
                           ipopt={"ipopt.tol": 1e-10})
    ctrl(np.full((3, 1), -0.5), np.zeros((2, 1)))
    assert ctrl.status == "solved"
    np.testing.assert_allclose(ctrl.plan["forces"], _oracle_plan(ctrl, ctrl.plan["lifted0"]),
                               atol=1e-7)


@pytest.mark.parametrize("kind, velocity", [("convex", "difference"), ("extended", "head")])
def test_numpy_program_derivatives_match_finite_differences(kind, velocity, small):
    ctrl = make_controller(kind, 1.0, 1.0, model=small(kind), horizon=4, velocity=velocity)
    program = ctrl._program
    rng = np.random.default_rng(0)
    w, z0 = 0.3 * rng.normal(size=program.n_w), 0.3 * rng.normal(size=program.n_z)
    lam, sigma, h = rng.normal(size=program.n_g), 0.7, 1e-6

    def dense(values, pattern):
        n_rows, n_cols, colind, rows = pattern
        M = np.zeros((n_rows, n_cols))
        for j in range(n_cols):
            M[rows[colind[j]:colind[j + 1]], j] = values[colind[j]:colind[j + 1]]
        return M

    def lagrangian_gradient(x):
        J = dense(program.constraint_jacobian(x, z0), program.jacobian_sparsity)
        return sigma * program.cost_gradient(x, z0) + J.T @ lam

    eye = np.eye(program.n_w)
    fd_grad = [(program.cost(w + h * e, z0) - program.cost(w - h * e, z0)) / (2 * h) for e in eye]
    fd_jac = [(program.constraints(w + h * e, z0) - program.constraints(w - h * e, z0)) / (2 * h)
              for e in eye]
    fd_hess = [(lagrangian_gradient(w + h * e) - lagrangian_gradient(w - h * e)) / (2 * h)
               for e in eye]
    np.testing.assert_allclose(program.cost_gradient(w, z0), fd_grad, atol=1e-6)
    J = dense(program.constraint_jacobian(w, z0), program.jacobian_sparsity)
    np.testing.assert_allclose(J, np.array(fd_jac).T, atol=1e-6)
    H = dense(program.lagrangian_hessian(w, z0, sigma, lam), program.hessian_sparsity)
    np.testing.assert_allclose(np.triu(np.array(fd_hess)), H, atol=1e-5)  # upper triangle


@pytest.mark.parametrize("kind", ["convex", "extended"])
def test_convex_plan_replays_through_the_model(kind, small):
    model = small(kind)
    ctrl = make_controller(kind, target=1.0, c_max=1.0, model=model, horizon=12)
    u = ctrl(np.full((3, 1), -0.5), np.zeros((2, 1)))
    plan = ctrl.plan
    assert ctrl.status == "solved" and u == plan["forces"][0]
    with torch.no_grad():  # the model's own rollout of the planned forces
        z0 = torch.as_tensor(plan["lifted0"][None], dtype=torch.float32)
        forces = torch.as_tensor(plan["forces"][None, :, None], dtype=torch.float32)
        x = model.rollout(z0, forces)[0, :, 0].numpy()
    tol = 1e-4 if kind == "convex" else 0.05  # extended: h(h^-1(v)) = v only approximately
    np.testing.assert_allclose(x, plan["positions"], atol=tol)


@pytest.mark.parametrize("kind", ["convex", "extended"])
def test_icnn_plan_keeps_a_bound_that_binds(kind, small):
    # with the training box's bound (5) the plan pushes beyond 0.3; with c_max = 0.3 the
    # solver's own plan (not the clipped force) stays inside and touches the bound
    model, y, u = small(kind), np.full((3, 1), -0.5), np.zeros((2, 1))
    free = make_controller(kind, 1.0, 5.0, model=model, horizon=12)
    free(y, u)
    assert np.abs(free.plan["forces"]).max() > 0.5
    ctrl = make_controller(kind, 1.0, 0.3, model=model, horizon=12)
    force = ctrl(y, u)
    forces = ctrl.plan["forces"]
    assert ctrl.status == "solved" and ctrl.clipped == 0 and force == forces[0]
    assert np.abs(forces).max() <= 0.3 * (1 + 1e-6)
    assert np.isclose(np.abs(forces), 0.3, rtol=1e-4).any()


def test_ccp_final_iterate_is_feasible_and_its_cost_is_honest(small):
    model = small("convex")
    programs = ConvexPrograms(model, target=1.0, c_max=1.0, horizon=5)
    z0 = np.linspace(-0.5, 0.5, model.config.n_z)
    plan = programs.ccp(z0)
    np.testing.assert_allclose(plan.lifted, plan.rolled, atol=1e-6)  # z_{k+1} = g(z_k, v_k)
    assert plan.slack.min() > -1e-6 and plan.slack.max() < 1e-6
    with torch.no_grad():  # the reported cost is that of the forces rolled out by the model
        x = model.rollout(torch.as_tensor(z0[None], dtype=torch.float32),
                          torch.as_tensor(plan.forces[None, :, None], dtype=torch.float32))
    V = programs._a * plan.forces[:, None] + programs._c
    assert plan.cost == pytest.approx(programs.plan_cost(plan.rolled, V))
    np.testing.assert_allclose(x[0, :, 0].numpy(), plan.rolled @ programs.C[0] + programs.d[0],
                               atol=1e-4)
    assert np.abs(plan.forces).max() <= 1.0 + 1e-6
    relaxed = programs.relaxation(z0)  # a lower bound on every feasible plan's cost
    assert relaxed.program_cost <= plan.cost + 1e-6 and relaxed.slack.min() > -1e-6


def test_relaxation_is_tight_for_a_monotone_cost_and_monotone_dynamics(small):
    model = make_controller("convex", model=small("convex"), solver="ccp").monotone_copy()
    g = AffineNet.from_icnn(model.dynamics.icnn)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 9))
    J = g.linearize(x).jacobian[:, :, :8]  # dg/dz: non-negative and contracting
    assert J.min() >= 0 and np.abs(J).sum(2).max() <= 0.9 + 1e-9
    ctrl = make_controller("convex", 1.0, 1.0, model=model, solver="ccp", horizon=6,
                           state_weights=np.ones(8))
    plan = ctrl.programs.relaxation(rng.normal(size=8))
    assert np.abs(plan.slack).max() < 1e-6  # the bound is attained: z_{k+1} = g
    assert plan.cost == pytest.approx(plan.program_cost, rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("velocity", ["head", "difference"])
def test_koopman_plan_is_the_optimum_of_the_bounded_qp(velocity, small):
    ctrl = make_controller("koopman", target=1.0, c_max=1.0, velocity=velocity)
    u = ctrl(np.full((3, 1), -1.0), np.zeros((2, 1)))
    forces, z0 = ctrl.plan["forces"], ctrl.plan["lifted0"]
    assert ctrl.status == "solved" and ctrl.clipped == 0 and u == forces[0]
    assert forces.shape == (ctrl.horizon,) and np.abs(forces).max() <= 1.0
    at_bound = np.abs(forces) > 1 - 1e-6
    assert at_bound.any() and not at_bound.all()  # the bound binds, and not everywhere
    # KKT of min 1/2 u'Hu + q'u s.t. |u| <= 1: no gradient inside, pointing out at the bound
    q = ctrl.qp.gradient(z0)
    grad, tol = ctrl.qp.hessian @ forces + q, 1e-6 * np.abs(q).max()
    assert np.abs(grad[~at_bound]).max() < tol
    assert (grad[at_bound] * np.sign(forces[at_bound])).max() < tol
    np.testing.assert_allclose(forces, oracle.koopman_qp(ctrl, z0), atol=1e-5)
    with pytest.raises(ValueError, match="needs a 'koopman' model"):
        make_controller("koopman", model=small("convex"))


@pytest.mark.parametrize("velocity", ["head", "difference"])
def test_condensed_qp_agrees_with_an_uncondensed_program(velocity):
    ctrl = make_controller("koopman", target=1.0, c_max=1.0, horizon=30, velocity=velocity)
    model64 = copy.deepcopy(ctrl.model).double()
    rng = np.random.default_rng(0)
    for _ in range(3):  # histories around the left well: the bound is active on some steps
        z0 = ctrl.state(-1 + 0.3 * rng.normal(size=(3, 1)), rng.uniform(-1, 1, size=(2, 1)))
        U = ctrl.qp.solve(z0)
        assert np.isclose(np.abs(U), 1.0, atol=1e-6).any()
        np.testing.assert_allclose(U[:, 0], oracle.koopman_qp(ctrl, z0), atol=1e-5)
        with torch.no_grad():  # the condensed outputs against the model's own float64 rollout
            x = model64.rollout(torch.as_tensor(z0[None]), torch.as_tensor(U[None]))[0, :, 0]
        np.testing.assert_allclose(ctrl.qp.outputs(z0, U)[:, 0], x.numpy(), atol=1e-9)


def test_a_bound_outside_the_training_box_is_refused(small):
    for build in (lambda m: ConvexPrograms(m, 1.0, 6.0), lambda m: ConvexMPC(m, 1.0, 6.0)):
        with pytest.raises(ValueError, match=r"must lie in \[-5, 5\] \(the model's training"):
            build(small("convex"))
    ConvexMPC(small("convex"), 1.0, 5.0, horizon=2)  # the box itself is allowed


def test_make_controller_picks_from_the_registry(small):
    ctrl = make_controller("extended", model=small("extended"), horizon=4)
    assert type(ctrl) is ExtendedMPC and ctrl.kind == "extended"
    ctrl = make_controller("convex", model=small("convex"), horizon=4)
    assert type(ctrl) is ConvexMPC and ctrl.kind == "convex"
    with pytest.raises(ValueError, match="needs a model of kind 'convex'"):
        ConvexMPC(small("extended"))
    with pytest.raises(ValueError, match="has no solver 'ccp'"):
        make_controller("extended", model=small("extended"), solver="ccp")
    with pytest.raises(ValueError, match=r"has no solver 'CLARABEL'; choose from \['osqp'\]"):
        make_controller("koopman", solver="CLARABEL")


@pytest.mark.parametrize("kind, velocity", [("convex", "head"), ("extended", "difference")])
def test_every_program_charges_the_one_tracking_cost(kind, velocity, small):
    # the IPOPT program's cost and constraints of a plan, the oracle's and the closed-loop
    # stage costs of the same outputs and forces are the same numbers
    ctrl = make_controller(kind, 1.0, 1.0, model=small(kind), horizon=6, velocity=velocity)
    ctrl(np.full((3, 1), -0.5), np.zeros((2, 1)))
    plan, program = ctrl.plan, ctrl._program
    w = np.r_[plan["lifted"].ravel(), plan["v"].ravel()]
    z0 = plan["lifted0"]
    Y = plan["lifted"] @ ctrl.C.T + ctrl.d
    x_now = ctrl.C[0] @ z0 + ctrl.d[0]
    want = ctrl.cost.stage(Y, plan["forces"], x_now=x_now).sum()
    assert program.cost(w, z0) == pytest.approx(want, rel=1e-10)
    nlp, forces = oracle.casadi_program(ctrl)
    f = ca.Function("f", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    rng = np.random.default_rng(0)
    for point in (w, w + 0.1 * rng.normal(size=w.shape)):
        cost, constraints = (np.asarray(a).ravel() for a in f(point, z0))
        assert cost[0] == pytest.approx(program.cost(point, z0), rel=1e-10)
        np.testing.assert_allclose(constraints, program.constraints(point, z0), atol=1e-10)
        np.testing.assert_allclose(np.asarray(forces(point, z0)).ravel(),
                                   program.forces(point, z0)[:, 0], atol=1e-12)


def test_tracking_cost_difference_velocity_reads_the_position_now():
    cost = TrackingCost(target=1.0, velocity="difference", dt=0.5)
    Y = np.array([[0.5], [1.0]])  # x_1, x_2 with x_0 = 0
    # (0.5 - 1)^2 + 0 + 0.1 (0.5 / 0.5)^2 + 0.1 (0.5 / 0.5)^2 + 0.01 (1 + 4)
    assert cost.stage(Y, [1.0, 2.0], x_now=0.0).sum() == pytest.approx(0.25 + 0.2 + 0.05)
    with pytest.raises(ValueError, match="needs the position now"):
        cost.residuals(Y)
    with pytest.raises(ValueError, match="velocity must be one of"):
        TrackingCost(velocity="finite")


@pytest.mark.parametrize("kind", ["convex", "extended"])
def test_cold_start_is_the_cheapest_candidate_rollout(kind, small):
    ctrl = make_controller(kind, 1.0, 1.0, model=small(kind), horizon=12)
    program, (N, n_z, n_u) = ctrl._program, ctrl._sizes
    z0 = ctrl.state(np.full((3, 1), -0.5), np.zeros((2, 1)))
    w = ctrl._cold_start(z0)
    assert np.abs(program.constraints(w, z0)[: N * n_z]).max() < 1e-4  # a model rollout
    with torch.no_grad():  # the old cold start: the model under zero force
        Z = ctrl.model.rollout_lifted(torch.as_tensor(z0[None], dtype=torch.float32),
                                      torch.zeros(1, N, n_u))[0].double().numpy()
    V = ctrl._encode(np.concatenate([z0[None], Z[:-1]]), np.zeros((N, n_u)))
    assert program.cost(w, z0) <= program.cost(np.r_[Z.ravel(), V.ravel()], z0) + 1e-9
    if kind == "convex":  # v is the force itself (an extended model's untrained map is not
        assert np.abs(program.forces(w, z0)).max() <= 1.0 + 1e-9  # invertible: no bound)


def test_limit_threads_limits_torch_and_blas_and_restores_both():
    from threadpoolctl import threadpool_info

    before = torch.get_num_threads()
    blas_before = [pool["num_threads"] for pool in threadpool_info()]
    assert blas_before, "numpy and torch load at least one BLAS / OpenMP pool"
    with limit_threads(1):
        assert torch.get_num_threads() == 1
        assert all(pool["num_threads"] == 1 for pool in threadpool_info())
    assert torch.get_num_threads() == before
    assert [pool["num_threads"] for pool in threadpool_info()] == blas_before
