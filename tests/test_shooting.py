"""The quadruped controllers' condensed program (ekm_lite.mpc._shooting) against the model
and against finite differences, in float64."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from problems import randomize, tiny_model

from ekm_lite.mpc._controller import SolveError
from ekm_lite.mpc._derivatives import AffineNet
from ekm_lite.mpc._shooting import ShootingProgram

N, N_U = 4, 3


def program(kind: str, seed: int = 0, q: float = 10.0, r_u: float = 0.1) -> ShootingProgram:
    model = tiny_model(kind, seed, n_u=N_U).double()
    randomize(model.dynamics, 0.3, seed)
    if kind == "extended":
        randomize(model.control_map, 0.3, seed + 1)
    C = np.zeros((1, model.config.n_z))
    C[0, 0] = 0.7  # an output scale that is not 1
    return ShootingProgram(model, N, C, np.array([0.1]), q, r_u), model


@pytest.mark.parametrize("kind", ["convex", "extended"])
def test_rollout_is_the_models(kind):
    p, model = program(kind)
    rng = np.random.default_rng(0)
    z0, U = rng.normal(size=model.config.n_z), rng.uniform(-1, 1, (N, N_U))
    Z, _ = p.rollout(z0, U)
    with torch.no_grad():
        expected = model.rollout_lifted(torch.tensor(z0)[None], torch.tensor(U)[None])[0]
    np.testing.assert_allclose(Z, expected.numpy(), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("kind", ["convex", "extended"])
def test_jacobian_against_finite_differences(kind):
    p, model = program(kind, seed=3)
    rng = np.random.default_rng(1)
    z0, U, ref = rng.normal(size=model.config.n_z), rng.uniform(-1, 1, (N, N_U)), np.zeros(N)
    r, J = p.residuals(z0, U, ref)
    assert r.shape == (N + N * N_U,) and J.shape == (N + N * N_U, N * N_U)
    fd = np.zeros_like(J)
    h = 1e-6
    for i in range(N * N_U):
        step = np.zeros(N * N_U)
        step[i] = h
        fd[:, i] = (p.residuals(z0, (U.ravel() + step).reshape(N, N_U), ref)[0]
                    - p.residuals(z0, (U.ravel() - step).reshape(N, N_U), ref)[0]) / (2 * h)
    np.testing.assert_allclose(J, fd, atol=1e-7 * np.abs(J).max())
    # causality: an output never depends on a later control
    com = J[:N].reshape(N, N, N_U)
    for k in range(N):
        assert np.all(com[k, k + 1:] == 0)


def test_vjp_is_the_jacobians_rows():
    net = AffineNet.from_icnn(randomize(tiny_model("convex").double().dynamics.icnn, 0.3))
    x = np.random.default_rng(2).normal(size=(1, net.layers[0][0].shape[1]))
    _, slopes = net.forward(x)
    adjoint = np.random.default_rng(3).normal(size=(5, net.out[0].shape[0]))
    np.testing.assert_allclose(net.vjp(slopes, adjoint), adjoint @ net.linearize(x).jacobian[0],
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", ["convex", "extended"])
def test_solve_is_a_stationary_point_in_the_box(kind):
    """The solution lowers the cost from the start and its projected gradient vanishes:
    a control strictly inside the box has a zero gradient; one at a bound, a gradient that
    pushes it outwards."""
    p, model = program(kind, seed=5, q=100.0, r_u=0.01)
    z0 = np.random.default_rng(4).normal(size=model.config.n_z)
    ref = np.full(N, 0.4)
    U0 = np.zeros((N, N_U))
    U, out, iterations = p.solve(z0, ref, U0, max_iterations=100, rtol=0, atol=1e-14)
    assert U.shape == (N, N_U) and out.shape == (N,) and 1 <= iterations <= 100
    assert np.all(np.abs(U) <= 1)
    r0, _ = p.residuals(z0, U0, ref)
    r, J = p.residuals(z0, U, ref)
    assert r @ r < r0 @ r0
    np.testing.assert_allclose(out, r[:N] / np.sqrt(p.q) + ref)
    g = (J.T @ r).reshape(N, N_U)
    inside = np.abs(U) < 1 - 1e-9
    assert np.abs(g[inside]).max(initial=0) < 1e-6 * max(1.0, r @ r)
    assert np.all(g[U >= 1 - 1e-9] <= 1e-6) and np.all(g[U <= -1 + 1e-9] >= -1e-6)


def test_a_non_finite_rollout_is_a_solve_error():
    p, model = program("convex")
    with pytest.raises(SolveError, match="finite"):
        p.solve(np.full(model.config.n_z, 1e300), np.zeros(N), np.zeros((N, N_U)), 3)


def test_only_icnn_models():
    with pytest.raises(ValueError, match="convex or extended"):
        ShootingProgram(tiny_model("koopman"), N, np.eye(1, 8), np.zeros(1))
