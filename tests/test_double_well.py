import math

import numpy as np
import pytest
import torch

from ekm_lite.data import _cache_dir as cache_dir
from ekm_lite.systems import DoubleWell
from ekm_lite.systems.double_well import _control_dataset, _RestStarts


def reference_step(x: float, v: float, c: float) -> tuple[float, float]:
    """The paper's scheme written out in plain floats: 10 substeps of dt/10, velocity first."""
    for _ in range(10):
        v = (v + 0.01 * (4 * x * (1 - x**2) + c)) * 0.99 ** (1 / 10)
        x = x + 0.01 * v
    return x, v


def test_one_step_matches_the_paper_scheme(rng):
    well = DoubleWell()
    state0 = rng.uniform(-1.5, 1.5, (64, 2))
    u = rng.uniform(-5, 5, (64, 1, 1))
    states = well.simulate(state0, u)
    expected = np.array([reference_step(x, v, c)
                         for (x, v), c in zip(state0, u[:, 0, 0], strict=True)])
    assert states.shape == (64, 2, 2)
    np.testing.assert_array_equal(states[:, 0], state0)
    np.testing.assert_allclose(states[:, 1], expected, rtol=0, atol=1e-12)


def test_hundred_steps_match_the_paper_scheme(rng):
    well = DoubleWell()
    state0 = np.array([[-1.0, 0.0], [0.3, -1.2], [1.1, 2.0]])
    u = rng.uniform(-5, 5, (3, 100, 1))
    states = well.simulate(state0, u)
    for b in range(3):
        x, v = state0[b]
        for k in range(100):
            x, v = reference_step(x, v, u[b, k, 0])
            np.testing.assert_allclose(states[b, k + 1], [x, v], rtol=0, atol=1e-8)


def test_rest_at_the_wells_and_the_hilltop():
    well = DoubleWell()
    for x in (-1.0, 0.0, 1.0):  # equilibria of the unforced field
        states = well.simulate(np.array([[x, 0.0]]), np.zeros((1, 50, 1)))
        np.testing.assert_allclose(states[0, :, 0], x, atol=1e-15)


def test_torch_path_equals_numpy_path(rng):
    well = DoubleWell()
    state0, u = rng.uniform(-1, 1, (8, 2)), rng.uniform(-5, 5, (8, 30, 1))
    expected = well.simulate(state0, u)
    got = well.simulate_torch(torch.tensor(state0), torch.tensor(u))
    assert got.dtype == torch.float64 and got.shape == (8, 31, 2)
    np.testing.assert_allclose(got.numpy(), expected, rtol=0, atol=1e-12)


def test_torch_path_is_differentiable():
    well = DoubleWell()
    state0 = torch.tensor([[0.2, 0.1]], dtype=torch.float64, requires_grad=True)
    u = torch.zeros(1, 3, 1, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda s, c: well.simulate_torch(s, c), (state0, u))


def test_vector_field_has_the_damping_of_the_scheme():
    well = DoubleWell()
    assert well.damping_rate == pytest.approx(-math.log(0.99) / 0.1)
    assert well.damping_rate == pytest.approx(0.1005, abs=1e-4)
    state = np.array([[0.5, 2.0]])
    f = well.vector_field(state, np.array([[1.5]]))
    expected_dv = 4 * 0.5 * (1 - 0.25) + 1.5 - well.damping_rate * 2.0
    np.testing.assert_allclose(f, [[2.0, expected_dv]])
    # the continuous field and the scheme agree to first order in dt over one small step
    small = DoubleWell(dt=1e-3, substeps=10, decay=0.99 ** (1e-3 / 0.1))  # same damping rate
    step = small.simulate(state, np.full((1, 1, 1), 1.5))[0, 1]
    np.testing.assert_allclose((step - state[0]) / 1e-3, f[0], rtol=1e-2)


def test_potential_and_force():
    x = np.linspace(-2, 2, 41)
    np.testing.assert_allclose(DoubleWell.potential(x), (1 - x**2) ** 2)
    h = 1e-6
    dU = (DoubleWell.potential(x + h) - DoubleWell.potential(x - h)) / (2 * h)
    np.testing.assert_allclose(DoubleWell.force(x), -dU, atol=1e-6)


def test_recover_state_is_exact(rng):
    well = DoubleWell()
    state0 = rng.uniform(-1.5, 1.5, (100, 2))
    u = rng.uniform(-5, 5, (100, 3, 1))
    states = well.simulate(state0, u)
    recovered = well.recover_state(states[:, :, :1], u)
    np.testing.assert_allclose(recovered, states[:, -1], atol=1e-10)


@pytest.mark.parametrize(
    "state0, controls, message",
    [
        (np.zeros((2,)), np.zeros((2, 5, 1)), "state0 must have 2 dimensions"),
        (np.zeros((2, 3)), np.zeros((2, 5, 1)), "last dimension 2"),
        (np.zeros((2, 2)), np.zeros((3, 5, 1)), "batch sizes differ"),
        (np.zeros((2, 2)), np.zeros((2, 5)), "controls must have 3 dimensions"),
        (np.array([[np.nan, 0.0]]), np.zeros((1, 5, 1)), "NaN or inf"),
        (np.zeros((1, 2)), np.full((1, 5, 1), np.inf), "NaN or inf"),
        (np.zeros((1, 2)), np.full((1, 5, 1), 5.5), r"controls must lie in \[-5, 5\]"),
    ],
)
def test_bad_input_raises_clear_errors(state0, controls, message):
    with pytest.raises(ValueError, match=message):
        DoubleWell().simulate(state0, controls)


def test_torch_bad_input():
    well = DoubleWell()
    with pytest.raises(ValueError, match="controls must have shape"):
        well.simulate_torch(torch.zeros(2, 2), torch.zeros(3, 4, 1))
    with pytest.raises(ValueError, match="finite"):
        well.simulate_torch(torch.full((1, 2), float("nan")), torch.zeros(1, 4, 1))


def test_dataset_is_seeded_cached_and_windowable(tmp_path, monkeypatch):
    monkeypatch.setenv("EKM_LITE_CACHE", str(tmp_path))  # a cache of its own: it counts files
    well = DoubleWell()
    data = well.dataset(n_steps=2_000, n_chains=4, seed=3, progress=False)
    assert data.y.shape == (4, 501, 1) and data.u.shape == (4, 500, 1)
    assert data.head.shape == (4, 501, 2) and data.head_names == ("x", "v")
    assert np.abs(data.u).max() <= 5 and data.n_steps == 2_000
    np.testing.assert_array_equal(data.y[..., 0], data.head[..., 0])
    # the recorded trajectory is the simulator's: re-simulating from the first state agrees
    resim = well.simulate(data.head[:, 0], data.u)
    np.testing.assert_allclose(resim, data.head, atol=1e-12)
    files = list(cache_dir().glob("double_well-*.npz"))
    assert len(files) == 1 and not list(cache_dir().glob("*.tmp"))
    again = well.dataset(n_steps=2_000, n_chains=4, seed=3, progress=False)
    np.testing.assert_array_equal(again.u, data.u)
    other = well.dataset(n_steps=2_000, n_chains=4, seed=4, progress=False)
    assert not np.allclose(other.u, data.u)
    assert len(list(cache_dir().glob("double_well-*.npz"))) == 2


def test_dataset_rejects_bad_sizes():
    with pytest.raises(ValueError, match="multiple of n_chains"):
        DoubleWell().dataset(n_steps=1001, n_chains=4, cache=False)


def test_rest_starts_begin_at_rest_anywhere_in_the_range_under_small_forces(tmp_path, monkeypatch):
    monkeypatch.setenv("EKM_LITE_CACHE", str(tmp_path))
    rest = _RestStarts(u_max=0.5, x_range=1.2)
    data = rest.dataset(n_steps=4_000, n_chains=200, seed=3)
    assert data.y.shape == (200, 21, 1) and data.u.shape == (200, 20, 1)
    assert data.head.shape == (200, 21, 2) and data.head_names == ("x", "v")
    # no burn-in: every chain is recorded from rest, its start uniform over [-1.2, 1.2]
    np.testing.assert_array_equal(data.head[:, 0, 1], 0.0)
    x0 = data.head[:, 0, 0]
    assert np.abs(x0).max() <= 1.2 and x0.min() < -1.1 and x0.max() > 1.1
    assert 0.3 < np.mean(np.abs(x0) < 0.6) < 0.7  # not only near the wells at +-1
    # forces uniform in [-0.5, 0.5], not the paper's [-5, 5]
    assert np.abs(data.u).max() <= 0.5 and np.abs(data.u).max() > 0.49
    assert 0.4 < np.mean(data.u > 0) < 0.6
    # the recorded trajectory is the system's under those forces; y observes the position
    np.testing.assert_array_equal(data.head, DoubleWell().simulate(data.head[:, 0], data.u))
    np.testing.assert_array_equal(data.y, data.head[..., :1])
    # seeded and cached under parameters of its own
    (path,) = tmp_path.glob("double_well_rest-*.npz")
    assert data.params["system"] == "double_well_rest" and data.params["u_max_rest"] == 0.5
    np.testing.assert_array_equal(rest.dataset(4_000, 200, 3, cache=False).u, data.u)
    assert not np.allclose(rest.dataset(4_000, 200, 4).u, data.u)
    assert len(list(tmp_path.glob("double_well_rest-*.npz"))) == 2
    with pytest.raises(ValueError, match="multiple of n_chains"):
        rest.dataset(n_steps=1_001, n_chains=4, seed=0, cache=False)


def test_rest_starts_simulate_the_well_they_are_given():
    slow = DoubleWell(decay=0.5)
    data = _RestStarts(well=slow).dataset(n_steps=200, n_chains=10, seed=0, cache=False)
    np.testing.assert_array_equal(data.head, slow.simulate(data.head[:, 0], data.u))
    assert not np.allclose(data.head, DoubleWell().simulate(data.head[:, 0], data.u))


def test_control_dataset_is_the_papers_chains_cut_up_then_rest_starts():
    data = _control_dataset(n_steps=4_000, seed=2, rest_share=0.5, rest_chain=20, cache=False)
    # 2,000 paper steps (50 chains of 40, cut in two) and 2,000 from rest (100 chains of 20)
    assert data.u.shape == (200, 20, 1) and data.y.shape == (200, 21, 1)
    assert data.head.shape == (200, 21, 2) and data.n_steps == 4_000
    assert data.head_names == ("x", "v") and data.params["system"] == "double_well_control"
    paper = DoubleWell().dataset(n_steps=2_000, n_chains=50, seed=2, cache=False,
                                 progress=False)
    for i in range(2):  # the pieces come piece by piece: the first 20 steps of every chain, ...
        for c in range(50):
            k, s = i * 50 + c, slice(i * 20, i * 20 + 21)  # a piece's last y is the next's first
            np.testing.assert_array_equal(data.y[k], paper.y[c, s])
            np.testing.assert_array_equal(data.u[k], paper.u[c, i * 20:i * 20 + 20])
            np.testing.assert_array_equal(data.head[k], paper.head[c, s])
    rest = _RestStarts().dataset(n_steps=2_000, n_chains=100, seed=1_002, cache=False)
    np.testing.assert_array_equal(data.u[100:], rest.u)
    np.testing.assert_array_equal(data.head[100:], rest.head)
    np.testing.assert_array_equal(data.y[100:], rest.y)
    assert data.params["parts"] == [paper.params, rest.params]


@pytest.mark.parametrize("share, n_rest_chains", [(0.0, 0), (0.25, 50), (1.0, 200)])
def test_control_dataset_rest_share_sets_how_many_chains_start_from_rest(share, n_rest_chains):
    data = _control_dataset(n_steps=4_000, seed=2, rest_share=share, rest_chain=20, cache=False)
    assert data.u.shape == (200, 20, 1)
    at_rest = data.head[:, 0, 1] == 0  # the paper's chains move after their burn-in
    assert at_rest.sum() == n_rest_chains and at_rest[200 - n_rest_chains:].all()
    assert (np.abs(data.u[at_rest]) <= 1).all()
    assert np.abs(data.u[~at_rest]).max(initial=0) <= 5
    if n_rest_chains < 200:
        assert np.abs(data.u[~at_rest]).max() > 1


def test_control_dataset_refuses_a_split_that_does_not_fit_the_chains():
    with pytest.raises(ValueError, match="multiple of rest_chain"):
        _control_dataset(n_steps=4_010, rest_share=0.5, rest_chain=20, cache=False)
