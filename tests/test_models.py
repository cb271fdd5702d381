import numpy as np
import pytest
import torch

from ekm_lite.models import (
    ConvexConfig,
    ExtendedConfig,
    KoopmanConfig,
    make_model,
)

KINDS = ["koopman", "convex", "extended"]


@pytest.mark.parametrize("kind", KINDS)
def test_shapes_and_predict_is_rollout_of_lift(tiny_model, kind):
    model = tiny_model(kind, u_box=5.0)
    assert model.history == 2 and model.outputs == ("x",)
    y, u, uf = torch.randn(3, 3, 1), torch.rand(3, 2, 1) * 10 - 5, torch.rand(3, 7, 1) * 10 - 5
    z = model.lift(y, u)
    assert z.shape == (3, 8) and z.dtype == torch.float32
    assert model.step(z, uf[:, 0]).shape == (3, 8)
    with torch.no_grad():
        out = model.rollout(z, uf)
    assert out.shape == (3, 7, 1)
    pred = model.predict(y.numpy(), u.numpy(), uf.numpy())
    assert pred.dtype == np.float64 and pred.shape == (3, 7, 1)
    np.testing.assert_allclose(pred, out.numpy(), rtol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_predict_rejects_bad_input(tiny_model, kind):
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
def test_lifted_dynamics_are_convex_in_state_and_control(tiny_model, kind):
    model = tiny_model(kind).double()
    with torch.no_grad():  # move away from the near-identity start
        for p in model.dynamics.parameters():
            p.add_(0.5 * torch.randn_like(p))
    a_z, b_z = torch.randn(2, 500, 8, dtype=torch.float64)
    a_v, b_v = torch.rand(2, 500, 1, dtype=torch.float64) * 2 - 1
    lam = torch.rand(500, 1, dtype=torch.float64)
    with torch.no_grad():
        mid = model.dynamics(lam * a_z + (1 - lam) * b_z, lam * a_v + (1 - lam) * b_v)
        chord = lam * model.dynamics(a_z, a_v) + (1 - lam) * model.dynamics(b_z, b_v)
    assert (mid <= chord + 1e-9).all()


def _perturb(module: torch.nn.Module, scale: float = 0.1) -> None:
    """Move every weight of ``module`` away from its initialization (the map starts as the
    identity, which cannot tell encode from decode, or the map from no map)."""
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn_like(p))


def test_extended_exposes_its_control_map(tiny_model):
    model = tiny_model("extended", u_box=5.0)
    h = model.control_map
    z, u = torch.randn(256, 8), torch.rand(256, 1) * 10 - 5  # u physical, in the box
    uf = torch.rand(256, 6, 1) * 10 - 5
    un = model.normalize_u(u)
    with torch.no_grad():
        assert torch.equal(h.encode(z, un), un)  # untrained: exactly the identity
        _perturb(h)
        v = h.encode(z, un)
        assert float((v - un).abs().max()) > 0.1  # no longer the identity
        # the model's step is the dynamics of the encoded control, not of the control
        torch.testing.assert_close(model.step(z, u), model.dynamics(z, v), rtol=0, atol=0)
        assert float((model.dynamics(z, un) - model.step(z, u)).abs().max()) > 1e-3
        before = model.rollout(z, uf)
        _perturb(h.decoder)  # the decoder is for optimizers: the rollout never calls it
        torch.testing.assert_close(model.rollout(z, uf), before, rtol=0, atol=0)
        _perturb(h.encoder)  # the encoder is in every step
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


@pytest.mark.parametrize("kind", ["bounded", "bounded_cubic"])
def test_a_bounded_map_is_inverse_and_in_the_v_box_for_any_weights(tiny_model, kind):
    model = tiny_model("extended", control_map=kind)
    h = model.control_map
    _perturb(h)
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
def test_an_observed_head_is_the_last_observation_exactly(tiny_model, kind):
    model = tiny_model(kind, observed_head=1)
    model.head_mean.fill_(0.3), model.head_scale.fill_(2.0)
    y, u = torch.randn(5, 3, 1), torch.rand(5, 2, 1) * 2 - 1
    z = model.lift(y, u)
    assert z.shape == (5, 8)
    torch.testing.assert_close(model.head(z)[:, 0], y[:, -1, 0])
    with pytest.raises(ValueError, match="observed_head"):
        make_model(kind, "small", observed_head=2)  # the double well observes one quantity


def test_a_fully_observed_state_has_no_lifting_network(tiny_model):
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
