import numpy as np
import pytest
import torch
from problems import random_trajectories, randomize, tiny_double_well, tiny_model

from ekm_lite.models import (
    ConvexConfig,
    ExtendedConfig,
    KoopmanConfig,
    make_model,
)

KINDS = ["koopman", "convex", "extended"]


def _linear_model(A, B, b, low, high, mean=(0.3, -1.0), scale=(2.0, 4.0)):
    """A Koopman model of the observations (y = (x, v), z = the normalized last y, no lifting
    network) with hand-set z' = A z + B normalize_u(u) + b and the control box [low, high]."""
    model = tiny_model("koopman", n_y=2, head=("x", "v"), n_out=2, n_z=2, observed_head=2)
    with torch.no_grad():
        model.A.weight.copy_(torch.tensor(A, dtype=torch.float32))
        model.B.weight.copy_(torch.tensor(B, dtype=torch.float32))
        model.B.bias.copy_(torch.tensor(b, dtype=torch.float32))
    model.u_low.fill_(low), model.u_high.fill_(high)
    model.head_mean.copy_(torch.tensor(mean)), model.head_scale.copy_(torch.tensor(scale))
    return model


def test_normalize_u_maps_an_asymmetric_box_onto_minus_one_one():
    model = tiny_model("koopman", n_u=2)
    model.u_low.copy_(torch.tensor([-1.0, 0.0]))
    model.u_high.copy_(torch.tensor([3.0, 10.0]))
    u = torch.tensor([[-1.0, 0.0], [3.0, 10.0], [1.0, 5.0], [0.0, 7.5]])
    expected = torch.tensor([[-1.0, -1.0], [1.0, 1.0], [0.0, 0.0], [-0.5, 0.5]])
    torch.testing.assert_close(model.normalize_u(u), expected, rtol=0, atol=1e-7)
    torch.testing.assert_close(model.denormalize_u(expected), u, rtol=0, atol=1e-6)
    w = torch.rand(64, 2) * 2 - 1
    torch.testing.assert_close(model.normalize_u(model.denormalize_u(w)), w)
    np.testing.assert_array_equal(model.u_bounds[0], [-1.0, 0.0])
    np.testing.assert_array_equal(model.u_bounds[1], [3.0, 10.0])


def test_a_koopman_step_on_an_asymmetric_box_is_a_z_plus_b_of_the_normalized_control():
    model = _linear_model(A=[[1.0, 2.0], [0.0, 1.0]], B=[[1.0], [-2.0]], b=[0.5, 0.0],
                          low=-1.0, high=3.0)
    z = torch.tensor([[1.0, 1.0]]).repeat(3, 1)
    u = torch.tensor([[3.0], [-1.0], [0.0]])  # normalized: 1, -1, -0.5
    # A z = (3, 1); + B u_n + b: (3 + u_n + 0.5, 1 - 2 u_n)
    expected = torch.tensor([[4.5, -1.0], [2.5, 3.0], [3.0, 2.0]])
    with torch.no_grad():
        torch.testing.assert_close(model.step(z, u), expected, rtol=0, atol=1e-6)


def test_predict_is_the_closed_form_of_linear_lifted_dynamics():
    """z_n = A^n z_0 + sum_j A^(n-1-j) (B u_j + b), z_0 the normalized last observation, in
    float64 by numpy; predict's outputs are head_scale * z + head_mean."""
    A = np.array([[0.9, 0.2], [-0.3, 0.8]])
    B, b = np.array([[0.5], [-1.0]]), np.array([0.1, -0.2])
    low, high = -1.0, 3.0
    model = _linear_model(A, B, b, low, high)
    rng = np.random.default_rng(0)
    y_hist = rng.normal(size=(4, 3, 2))
    u_hist = rng.uniform(low, high, (4, 2, 1))
    u_future = rng.uniform(low, high, (4, 7, 1))
    mean, scale = np.array([0.3, -1.0]), np.array([2.0, 4.0])
    u_n = (u_future[..., 0] - (low + high) / 2) / ((high - low) / 2)  # (4, 7)
    z0 = (y_hist[:, -1] - mean) / scale  # (4, 2)
    expected = np.empty((4, 7, 2))
    for n in range(1, 8):
        z = z0 @ np.linalg.matrix_power(A, n).T
        for j in range(n):
            z = z + (u_n[:, j, None] * B[:, 0] + b) @ np.linalg.matrix_power(A, n - 1 - j).T
        expected[:, n - 1] = z * scale + mean
    prediction = model.predict(y_hist, u_hist, u_future)
    assert prediction.dtype == np.float64 and prediction.shape == (4, 7, 2)
    np.testing.assert_allclose(prediction, expected, rtol=1e-5, atol=1e-5)
    model.config.n_out = 1  # the first head quantity only
    np.testing.assert_allclose(model.predict(y_hist, u_hist, u_future), expected[..., :1],
                               rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match=r"u_future must lie in \[-1, 3\]"):
        model.predict(y_hist, u_hist, np.full((4, 7, 1), -1.5))


@pytest.mark.parametrize("kind", KINDS)
def test_predict_is_causal_in_the_future_controls(kind):
    """Output k (the state after k + 1 steps) depends on u_future[:, :k+1] only, and does
    depend on u_future[:, k]: the rollout steps once per control, in order."""
    model = tiny_model(kind, u_box=5.0)
    assert model.history == 2 and model.outputs == ("x",)
    with torch.no_grad():  # away from the near-identity start: every control shows
        randomize(model, scale=0.3)
    rng = np.random.default_rng(1)
    y, u, uf = rng.normal(size=(3, 3, 1)), rng.uniform(-5, 5, (3, 2, 1)), \
        rng.uniform(-5, 5, (3, 7, 1))
    pred = model.predict(y, u, uf)
    assert pred.dtype == np.float64 and pred.shape == (3, 7, 1)
    np.testing.assert_array_equal(model.predict(y, u, uf[:, :4]), pred[:, :4])
    changed = uf.copy()
    changed[:, 4] = -changed[:, 4]
    other = model.predict(y, u, changed)
    np.testing.assert_array_equal(other[:, :4], pred[:, :4])
    assert np.abs(other[:, 4:] - pred[:, 4:]).min() > 0
    z = model.lift(torch.as_tensor(y, dtype=torch.float32), torch.as_tensor(u,
                                                                        dtype=torch.float32))
    assert z.shape == (3, 8) and z.dtype == torch.float32


@pytest.mark.parametrize("kind", KINDS)
def test_predict_rejects_bad_input(kind):
    model = tiny_model(kind, u_box=5.0)
    y, u, uf = np.zeros((2, 3, 1)), np.zeros((2, 2, 1)), np.zeros((2, 5, 1))
    with pytest.raises(ValueError, match="history \\+ 1 = 3"):
        model.predict(np.zeros((2, 4, 1)), u, uf)
    with pytest.raises(ValueError, match="NaN or inf"):
        model.predict(y, u, np.full((2, 5, 1), np.nan))
    box = r"u_future must lie in \[-5, 5\] \(the control box the model was trained on\)"
    with pytest.raises(ValueError, match=box):
        model.predict(y, u, np.full((2, 5, 1), 5.5))
    with pytest.raises(ValueError, match="batch sizes differ"):
        model.predict(y, u[:1], uf)


@pytest.mark.parametrize("kind", ["convex", "extended"])
def test_lifted_dynamics_are_convex_in_state_and_control(kind):
    model = tiny_model(kind).double()
    randomize(model.dynamics, scale=0.5)  # away from the near-identity start
    a_z, b_z = torch.randn(2, 500, 8, dtype=torch.float64)
    a_v, b_v = torch.rand(2, 500, 1, dtype=torch.float64) * 2 - 1
    lam = torch.rand(500, 1, dtype=torch.float64)
    with torch.no_grad():
        mid = model.dynamics(lam * a_z + (1 - lam) * b_z, lam * a_v + (1 - lam) * b_v)
        chord = lam * model.dynamics(a_z, a_v) + (1 - lam) * model.dynamics(b_z, b_v)
    assert (mid <= chord + 1e-9).all()


def test_extended_exposes_its_control_map():
    model = tiny_model("extended", u_box=5.0)
    h = model.control_map
    z, u = torch.randn(256, 8), torch.rand(256, 1) * 10 - 5  # u physical, in the box
    uf = torch.rand(256, 6, 1) * 10 - 5
    un = model.normalize_u(u)
    with torch.no_grad():
        assert torch.equal(h.encode(z, un), un)  # untrained: exactly the identity
        randomize(h, scale=0.1)
        v = h.encode(z, un)
        assert float((v - un).abs().max()) > 0.1  # no longer the identity
        # the model's step is the dynamics of the encoded control, not of the control
        torch.testing.assert_close(model.step(z, u), model.dynamics(z, v), rtol=0, atol=0)
        assert float((model.dynamics(z, un) - model.step(z, u)).abs().max()) > 1e-3
        before = model.rollout(z, uf)
        # the decoder is for optimizers: the rollout never calls it
        randomize(h.decoder, scale=0.1, seed=1)
        torch.testing.assert_close(model.rollout(z, uf), before, rtol=0, atol=0)
        randomize(h.encoder, scale=0.1, seed=2)  # the encoder is in every step
        assert float((model.rollout(z, uf) - before).abs().max()) > 1e-3
        roundtrip = lambda: float((h.decode(z, h.encode(z, un)) - un).abs().max())  # noqa: E731
        assert roundtrip() > 0.1  # a perturbed autoencoder is not inverse ...
    optimizer = torch.optim.Adam(h.parameters(), lr=1e-2)
    generator = torch.Generator().manual_seed(0)
    for _ in range(200):  # ... until its own cyclic and bound terms train it to be
        loss = sum(h.losses(z, generator).values())
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        assert roundtrip() < 0.03
        assert float((h.encode(z, un) - un).abs().max()) > 0.02  # and it still bends u
    assert model.v_bounds == (-1.0, 1.0)


def test_the_cubic_map_is_inverse_and_in_the_v_box_for_any_weights():
    model = tiny_model("extended", control_map="bounded_cubic")
    h = model.control_map
    randomize(h, scale=0.1)
    z, u = torch.randn(256, 8), torch.rand(256, 1) * 2 - 1
    with torch.no_grad():
        v = h.encode(z, u)
        assert float((v - u).abs().max()) > 0.1
        low, high = model.v_bounds
        assert bool(((v >= low) & (v <= high)).all())
        torch.testing.assert_close(h.decode(z, v), u, atol=1e-5, rtol=0)
        torch.testing.assert_close(model.step_normalized(z, u), model.dynamics(z, v))


def test_configs_and_names():
    assert KoopmanConfig.paper().n_z == 256 and KoopmanConfig.paper().lift_depth == 10
    assert ConvexConfig.paper().icnn_width == 256
    assert ExtendedConfig.paper().map_width == 512 and ExtendedConfig.paper().lift_width == 512
    assert ExtendedConfig.small().n_z < ExtendedConfig.paper().n_z
    big = make_model("koopman", "small", n_y=40, n_u=12, head=("com",), n_out=1)
    assert big.lift(torch.zeros(2, 3, 40), torch.zeros(2, 2, 12)).shape == (2, 32)
    with pytest.raises(ValueError, match="unknown model 'linear'"):
        make_model("linear")
    with pytest.raises(ValueError, match="unknown config"):
        make_model("convex", "huge")
    with pytest.raises(ValueError, match="needs a ConvexConfig"):
        make_model("convex", KoopmanConfig.small())


@pytest.mark.parametrize("kind", KINDS)
def test_an_observed_head_is_the_last_observation_exactly(kind):
    model = tiny_model(kind, observed_head=1)
    model.head_mean.fill_(0.3), model.head_scale.fill_(2.0)
    y, u = torch.randn(5, 3, 1), torch.rand(5, 2, 1) * 2 - 1
    z = model.lift(y, u)
    assert z.shape == (5, 8)
    torch.testing.assert_close(model.head(z)[:, 0], y[:, -1, 0])
    with pytest.raises(ValueError, match="observed_head"):
        make_model(kind, "small", observed_head=2)  # the double well observes one quantity


def test_a_fully_observed_state_has_no_lifting_network():
    """observed_head == n_z: z is the normalized last observation (here a linear model of the
    observations, DMDc's form), and nothing else is lifted."""
    model = tiny_model("koopman", n_y=2, head=("x", "v"), n_z=2, observed_head=2)
    assert model.lift_net is None
    model.head_mean.copy_(torch.tensor([0.3, -1.0]))
    model.head_scale.copy_(torch.tensor([2.0, 4.0]))
    y, u = torch.randn(5, 3, 2), torch.rand(5, 2, 1) * 2 - 1
    z = model.lift(y, u)
    torch.testing.assert_close(z, (y[:, -1] - model.head_mean) / model.head_scale)
    torch.testing.assert_close(model.head(z), y[:, -1])


@pytest.mark.parametrize("overrides, message", [
    ({"n_zz": 3}, r"unknown KoopmanConfig fields \['n_zz'\]; known: \["),
    ({"n_z": -3}, r"^n_z: must be an integer >= 1, got -3$"),
    ({"lift_width": 2.5}, r"^lift_width: must be an integer >= 1, got 2.5$"),
    ({"lift_depth": True}, r"^lift_depth: must be an integer >= 1, got True$"),
    ({"history": -1}, r"^history: must be an integer >= 0, got -1$"),
])
def test_a_model_config_names_the_field_it_refuses(overrides, message):
    with pytest.raises(ValueError, match=message):
        make_model("koopman", "small", **overrides)
    assert make_model("koopman", "small", history=0).history == 0  # no past: allowed


def test_an_extended_config_checks_its_own_fields():
    with pytest.raises(ValueError, match=r"^bound_decoder: must be true or false, got 'yes'$"):
        make_model("extended", "small", bound_decoder="yes")
    with pytest.raises(ValueError, match=r"^map_width: must be an integer >= 1, got 0$"):
        make_model("extended", "small", map_width=0)
    with pytest.raises(ValueError, match="unknown control_map 'bounded'"):  # the retired one
        make_model("extended", "small", control_map="bounded")


class _StubMap(torch.nn.Module):
    """A control map given by two functions; it records every control it encodes."""

    def __init__(self, encode, decode, bound_decoder=True, image=None):
        super().__init__()
        self._encode, self._decode, self.bound_decoder = encode, decode, bound_decoder
        if image is not None:
            self.image = image
        self.seen_u, self.seen_z = [], []

    def encode(self, z, u):
        self.seen_u.append(u.clone())
        self.seen_z.append(z.clone())
        return self._encode(u)

    def decode(self, z, v):
        return self._decode(v)


def test_map_errors_sample_the_whole_box_of_two_controls():
    data = random_trajectories(n_chains=3, n_steps=40, n_u=2)
    model = tiny_model("extended", n_u=2, head=("x",))
    swap = lambda u: u.flip(-1)  # noqa: E731  exactly invertible, and the identity on u1 = u2
    model.control_map = _StubMap(swap, swap)
    errors = model.map_errors(data, n=50, per_state=21)
    assert errors == {"roundtrip_u_max_pct": 0.0, "roundtrip_u_rms_pct": 0.0,
                      "roundtrip_v_max_pct": 0.0, "roundtrip_v_rms_pct": 0.0,
                      "out_of_bounds_max_pct": 0.0}
    u = model.control_map.seen_u[0]  # the controls it sampled (h(u) comes first)
    assert u.shape == (50 * 21, 2) and float(u.abs().max()) <= 1
    assert float((u[:, 0] - u[:, 1]).abs().median()) > 0.3  # not the diagonal
    for signs in ([1, 1], [1, -1], [-1, 1], [-1, -1]):  # every corner of the box
        assert bool(((u * torch.tensor(signs)) > 0.8).all(-1).any()), signs
    # the lifted states are those of the data's histories: y_s..y_{s+T}, u_s..u_{s+T-1}
    T = model.history
    with torch.no_grad():
        every = torch.cat([
            model.lift(torch.as_tensor(data.y[c, s:s + T + 1][None], dtype=torch.float32),
                       torch.as_tensor(data.u[c, s:s + T][None], dtype=torch.float32))
            for c in range(3) for s in range(40 - T)])
        distance = (model.control_map.seen_z[0][:, None] - every[None]).abs().amax(-1)
    assert float(distance.min(1).values.max()) < 1e-6

    # a decoder that is not the encoder's inverse reads as one, off the diagonal only
    model.control_map = _StubMap(swap, lambda v: v)
    broken = model.map_errors(data, n=50, per_state=21)
    assert broken["roundtrip_u_max_pct"] > 150 and broken["roundtrip_u_rms_pct"] > 50
    assert broken["roundtrip_v_max_pct"] > 150


def test_map_errors_read_bounds_and_a_state_dependent_image():
    data = random_trajectories(n_chains=3, n_steps=40, n_u=2)
    model = tiny_model("extended", n_u=2, head=("x",))
    model.control_map = _StubMap(lambda u: 1.5 * u, lambda v: v / 1.5)  # leaves the v-box
    errors = model.map_errors(data, n=50)
    assert errors["roundtrip_u_max_pct"] < 1e-4 and 40 < errors["out_of_bounds_max_pct"] <= 50
    # inverse on its image [-0.5, 0.5]: the v side samples the image, not the whole v-box
    half = lambda z: (torch.full((len(z), 2), -0.5), torch.full((len(z), 2), 0.5))  # noqa: E731
    model.control_map = _StubMap(lambda u: 0.5 * u, lambda v: 2 * v, image=half)
    errors = model.map_errors(data, n=50)
    assert max(errors.values()) < 1e-4  # h^-1 of the whole v-box would leave the box by 100%
    model.control_map = _StubMap(lambda u: 0.5 * u, lambda v: 2 * v)
    assert model.map_errors(data, n=50)["out_of_bounds_max_pct"] > 90
    # an unbounded decoder may leave the control box: only h(u) counts then
    model.control_map = _StubMap(lambda u: 0.5 * u, lambda v: 2 * v, bound_decoder=False)
    assert model.map_errors(data, n=50)["out_of_bounds_max_pct"] == 0


def test_map_errors_grid_one_control_and_read_the_cubic_map_as_exact():
    data = tiny_double_well(n_steps=2_000, n_chains=2, seed=3)
    model = tiny_model("extended")
    model.control_map = _StubMap(lambda u: u, lambda v: v)
    assert max(model.map_errors(data, n=8, per_state=5).values()) == 0
    u = model.control_map.seen_u[0]
    torch.testing.assert_close(u[:, 0], torch.linspace(-1, 1, 5).repeat(8))
    model = tiny_model("extended", control_map="bounded_cubic")
    randomize(model.control_map, scale=0.3)
    model.set_normalization(data.y, -5.0, 5.0, data.head)
    errors = model.map_errors(data, n=64)
    assert errors["roundtrip_u_max_pct"] < 0.05 and errors["out_of_bounds_max_pct"] == 0
