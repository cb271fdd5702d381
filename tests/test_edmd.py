import numpy as np
import pytest

from ekm_lite.baselines import RBF, EDMDc, Identity, Polynomial, TimeDelay
from ekm_lite.data import TrajectorySet
from ekm_lite.data import _make_windows as make_windows
from ekm_lite.systems import DoubleWell

pykoop = pytest.importorskip("pykoop", reason="pykoop is the test-only cross-check")


def to_pykoop(data: TrajectorySet) -> np.ndarray:
    """Episode feature, states, inputs per row; the last row's input is never used by EDMD."""
    rows = []
    for c in range(data.u.shape[0]):
        u = np.concatenate([data.u[c], np.zeros((1, data.u.shape[2]))], 0)
        rows.append(np.concatenate([np.full((len(u), 1), c), data.y[c], u], 1))
    return np.concatenate(rows, 0)


@pytest.fixture(scope="module")
def well_data():
    well = DoubleWell()
    train = well.dataset(n_steps=20_000, n_chains=4, seed=5, progress=False, cache=False)
    test = well.dataset(n_steps=2_000, n_chains=2, seed=6, progress=False, cache=False)
    return train, test


def pykoop_predictions(kp, windows, T, relift):
    out = []
    for k in range(len(windows)):
        U = np.concatenate([windows.u_hist[k], windows.u_future[k], np.zeros((1, 1))], 0)
        traj = kp.predict_trajectory(windows.y_hist[k], U, relift_state=relift,
                                     episode_feature=False)
        out.append(traj[T + 1:])
    return np.stack(out)


@pytest.mark.parametrize("relift, alpha", [(False, 0.0), (True, 0.0), (False, 1e-2)])
def test_polynomial_edmdc_matches_pykoop(well_data, relift, alpha):
    train, test = well_data
    T = 2
    kp = pykoop.KoopmanPipeline(
        lifting_functions=[
            ("delay", pykoop.DelayLiftingFn(n_delays_state=T, n_delays_input=0)),
            ("split", pykoop.SplitPipeline(
                lifting_functions_state=[("poly", pykoop.PolynomialLiftingFn(order=3))])),
        ],
        regressor=pykoop.Edmd(alpha=alpha),
    ).fit(to_pykoop(train), n_inputs=1, episode_feature=True)
    mine = EDMDc(Identity() + Polynomial(3), TimeDelay(T, controls=False), alpha=alpha).fit(train)
    windows = make_windows(test, history=T, horizon=20).subset(slice(0, 10))
    ours = mine.predict(windows.y_hist, windows.u_hist, windows.u_future, relift=relift)
    theirs = pykoop_predictions(kp, windows, T, relift)
    assert ours.shape == theirs.shape == (10, 20, 1)
    np.testing.assert_allclose(ours[:, 0], theirs[:, 0], rtol=0, atol=1e-9)  # one step
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-6)  # 20 steps, ill-conditioned


def test_delay_dmdc_with_past_controls_matches_pykoop(well_data):
    train, test = well_data
    T = 3
    kp = pykoop.KoopmanPipeline(
        lifting_functions=[("delay", pykoop.DelayLiftingFn(n_delays_state=T, n_delays_input=T))],
        regressor=pykoop.Edmd(),
    ).fit(to_pykoop(train), n_inputs=1, episode_feature=True)
    # past controls are state coordinates here and inputs in pykoop: the same estimator only
    # without ridge (a penalty would also shrink our exact shift of the past controls)
    mine = EDMDc(Identity(), TimeDelay(T, controls=True)).fit(train)
    windows = make_windows(test, history=T, horizon=30).subset(slice(0, 10))
    ours = mine.predict(windows.y_hist, windows.u_hist, windows.u_future)
    theirs = pykoop_predictions(kp, windows, T, relift=False)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9)


def test_recovers_a_linear_system_exactly(rng):
    A = np.array([[0.9, 0.2], [-0.1, 0.8]])
    B = np.array([[0.0], [0.5]])
    x = np.zeros((3, 201, 2))
    x[:, 0] = rng.normal(size=(3, 2))
    u = rng.uniform(-1, 1, (3, 200, 1))
    for k in range(200):
        x[:, k + 1] = x[:, k] @ A.T + u[:, k] @ B.T
    data = TrajectorySet(y=x, u=u, head=x, head_names=("a", "b"))
    model = EDMDc(Identity(), TimeDelay(0, controls=False)).fit(data, n_outputs=2)
    np.testing.assert_allclose(model.A, A, atol=1e-10)
    np.testing.assert_allclose(model.B, B, atol=1e-10)
    w = make_windows(data, history=0, horizon=50)
    np.testing.assert_allclose(model.predict(w.y_hist, w.u_hist, w.u_future), w.head, atol=1e-8)


def test_dictionaries_compose():
    X = np.array([[1.0, 2.0], [3.0, -1.0]])
    lift = Identity() + Polynomial(2, bias=True)
    np.testing.assert_allclose(lift.transform(X)[0], [1, 2, 1, 1, 2, 4])
    assert lift.names(["a", "b"]) == ["a", "b", "1", "a*a", "a*b", "b*b"]
    rbf = RBF(n_centers=2, width=1.0).fit(X)
    features = rbf.transform(X)
    assert features.shape == (2, 2) and np.allclose(np.sort(features.max(0)), 1.0)
    assert TimeDelay(2).names(1, 1) == ["y0[k]", "y0[k-1]", "y0[k-2]", "u0[k-1]", "u0[k-2]"]


def test_predict_errors(well_data):
    train, _ = well_data
    model = EDMDc(Identity(), TimeDelay(2)).fit(train)
    assert model.history == 2 and model.outputs == ("x",)
    with pytest.raises(ValueError, match="history \\+ 1 = 3 observations"):
        model.predict(np.zeros((1, 2, 1)), np.zeros((1, 2, 1)), np.zeros((1, 5, 1)))
    with pytest.raises(ValueError, match="batch sizes differ"):
        model.predict(np.zeros((2, 3, 1)), np.zeros((1, 2, 1)), np.zeros((1, 5, 1)))
    with pytest.raises(ValueError, match="NaN or inf"):
        model.predict(np.full((1, 3, 1), np.nan), np.zeros((1, 2, 1)), np.zeros((1, 5, 1)))
    with pytest.raises(ValueError, match="must be fit"):
        EDMDc().predict(np.zeros((1, 2, 1)), np.zeros((1, 1, 1)), np.zeros((1, 5, 1)))
    with pytest.raises(ValueError, match="unknown RBF kind"):
        RBF(kind="cubic")


def test_with_relift_shares_the_fit(well_data):
    train, test = well_data
    linear = EDMDc(Identity() + Polynomial(2), TimeDelay(2)).fit(train)
    relifted = linear.with_relift()
    assert relifted.A is linear.A and relifted.relift and not linear.relift
    w = make_windows(test, history=2, horizon=10)
    np.testing.assert_array_equal(
        relifted.predict(w.y_hist, w.u_hist, w.u_future),
        linear.predict(w.y_hist, w.u_hist, w.u_future, relift=True))
