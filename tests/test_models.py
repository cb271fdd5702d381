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


def tiny(kind, **kw):
    torch.manual_seed(0)
    model = make_model(kind, "small", n_z=8, lift_width=16, lift_depth=2, **(
        {} if kind == "koopman" else {"icnn_width": 8}), **(
        {"map_width": 8} if kind == "extended" else {}), **kw)
    model.set_normalization(np.random.default_rng(0).normal(size=(100, model.config.n_y)),
                            -5.0, 5.0, np.random.default_rng(1).normal(size=(100, 2)))
    return model.eval()


@pytest.mark.parametrize("kind", KINDS)
def test_shapes_and_predict_is_rollout_of_lift(kind):
    model = tiny(kind)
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
def test_predict_rejects_bad_input(kind):
    model = tiny(kind)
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
    model = tiny(kind).double()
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


def test_extended_exposes_its_control_map():
    model = tiny("extended")
    z, u = torch.randn(4, 8), torch.rand(4, 1) * 2 - 1
    v = model.control_map.encode(z, u)
    assert torch.allclose(model.control_map.decode(z, v), u, atol=1e-6)
    assert model.v_bounds == (-1.0, 1.0)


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


@pytest.mark.parametrize("kind", ["koopman", "convex", "extended"])
def test_an_observed_head_is_the_last_observation_exactly(kind):
    torch.manual_seed(0)
    sizes = {"koopman": {}, "convex": {"icnn_width": 8},
             "extended": {"icnn_width": 8, "map_width": 8}}[kind]
    model = make_model(kind, "small", n_z=6, lift_width=8, lift_depth=1, observed_head=1,
                       **sizes)
    model.head_mean.fill_(0.3), model.head_scale.fill_(2.0)
    y, u = torch.randn(5, 3, 1), torch.rand(5, 2, 1) * 2 - 1
    z = model.lift(y, u)
    assert z.shape == (5, 6)
    torch.testing.assert_close(model.head(z)[:, 0], y[:, -1, 0])
    with pytest.raises(ValueError, match="observed_head"):
        make_model(kind, "small", observed_head=2)  # the double well observes one quantity
