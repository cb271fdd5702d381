import numpy as np
import pytest

from ekm_lite.baselines import CarlemanDoubleWell, OracleDoubleWell
from ekm_lite.baselines.carleman import _carleman_matrices, _monomial_exponents
from ekm_lite.data import _make_windows as make_windows
from ekm_lite.metrics import valid_horizon
from ekm_lite.systems import DoubleWell


def test_order_one_is_the_linearization_at_the_origin():
    model = CarlemanDoubleWell(order=1)
    g = DoubleWell().damping_rate
    assert model.exponents == [(0, 0), (1, 0), (0, 1)]  # 1, x, v
    np.testing.assert_allclose(model.A, [[0, 0, 0], [0, 0, 1], [0, 4, -g]])
    np.testing.assert_allclose(model.N, [[0, 0, 0], [0, 0, 0], [1, 0, 0]])


def test_generator_is_exact_below_the_truncation(rng):
    """For monomials of degree <= order - 2 no term is truncated: (A + uN) m(s) = d/dt m(s)."""
    order = 6
    model = CarlemanDoubleWell(order=order)
    well = DoubleWell()
    s, u = rng.uniform(-1.5, 1.5, (20, 2)), rng.uniform(-5, 5, (20, 1))
    f = well.vector_field(s, u)  # (20, 2)
    m = model.lift(s)
    lhs = m @ model.A.T + u * (m @ model.N.T)
    for row, (a, b) in enumerate(model.exponents):
        if a + b > order - 2:
            continue
        dm_dx = a * s[:, 0] ** max(a - 1, 0) * s[:, 1] ** b
        dm_dv = b * s[:, 0] ** a * s[:, 1] ** max(b - 1, 0)
        np.testing.assert_allclose(lhs[:, row], dm_dx * f[:, 0] + dm_dv * f[:, 1], atol=1e-9)


def test_higher_order_follows_the_continuous_flow_longer():
    fine = DoubleWell(substeps=4000)  # nearly the continuous flow, same damping rate
    state, u = np.array([[0.2, 0.1]]), np.full((1, 3, 1), 0.3)
    truth = fine.simulate(state, u)[0, 1:]
    errors = [np.abs(CarlemanDoubleWell(o).simulate(state, u)[0, 1:, 1:3] - truth).max()
              for o in (1, 3, 5)]
    assert errors[0] > 10 * errors[1] > 10 * errors[2]
    assert errors[2] < 1e-5


def test_monomial_basis_sizes():
    for order in range(1, 6):
        assert len(_monomial_exponents(2, order)) == (order + 1) * (order + 2) // 2
    exps, A, N = _carleman_matrices([{(1,): -1.0}], [{(0,): 1.0}], 3)  # dx/dt = -x + u
    assert exps == [(0,), (1,), (2,), (3,)]
    np.testing.assert_allclose(np.diag(A), [0, -1, -2, -3])  # d/dt x^k = -k x^k + k u x^(k-1)
    np.testing.assert_allclose(N[3, 2], 3)


def test_predict_shapes_and_errors():
    model = CarlemanDoubleWell(order=3)
    out = model.predict(-np.ones((4, 2, 1)), np.zeros((4, 1, 1)), np.zeros((4, 7, 1)))
    assert out.shape == (4, 7, 1) and out.dtype == np.float64
    # at rest in the left well the truncated system drifts: it is expanded about x = 0
    assert abs(out[0, 0, 0] + 1) < 1e-3 and abs(out[0, -1, 0] + 1) > 1e-2
    with pytest.raises(ValueError, match="order must be >= 1"):
        CarlemanDoubleWell(order=0)
    with pytest.raises(ValueError, match="u_future must have 3 dimensions"):
        model.predict(np.zeros((1, 2, 1)), np.zeros((1, 1, 1)), np.zeros((1, 7)))


def test_exact_oracle_follows_the_truth_and_a_velocity_error_does_not():
    data = DoubleWell().dataset(n_steps=4_000, n_chains=4, seed=7, progress=False, cache=False)
    w = make_windows(data, history=2, horizon=100)
    exact = OracleDoubleWell(0.0, history=2).predict(w.y_hist, w.u_hist, w.u_future)
    np.testing.assert_allclose(exact, w.head[..., :1], atol=1e-8)
    off = OracleDoubleWell(0.1, history=2).predict(w.y_hist, w.u_hist, w.u_future)
    assert np.median(valid_horizon(off, w.head[..., :1], 0.1)) < 100
