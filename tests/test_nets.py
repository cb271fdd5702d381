import pytest
import torch
from problems import randomize

from ekm_lite.nets import ICNN, ControlMap, CubicBoundedMap, ResidualMLP


@pytest.mark.parametrize("activation", ["softplus", "relu"])
@pytest.mark.parametrize("depth", [1, 2, 3])
def test_icnn_is_convex_along_random_segments_in_all_inputs(activation, depth):
    torch.manual_seed(depth)
    g = randomize(ICNN(6, 4, width=32, depth=depth, activation=activation).double())
    a, b = torch.randn(2, 2000, 6, dtype=torch.float64) * 3
    lam = torch.rand(2000, 1, dtype=torch.float64)
    with torch.no_grad():
        mid = g(lam * a + (1 - lam) * b)
        chord = lam * g(a) + (1 - lam) * g(b)
    assert (mid <= chord + 1e-9).all()
    # and the network is not merely affine: strict convexity shows somewhere
    assert (chord - mid).max() > 1e-3


def test_icnn_hidden_weights_stay_nonnegative_under_any_parameters():
    g = randomize(ICNN(3, 2, width=8, depth=3), scale=10.0)
    for raw in [*g.U, g.U_out]:
        assert (ICNN.positive(raw) >= 0).all()
    with pytest.raises(ValueError, match="unknown activation"):
        ICNN(3, 2, activation="tanh")


@pytest.mark.parametrize("net, inputs", [
    (lambda: ResidualMLP(3, 2, width=6, depth=3), lambda: (torch.randn(4, 3),)),
    (lambda: ICNN(3, 2, width=6, depth=2), lambda: (torch.randn(4, 3),)),
])
def test_gradcheck_float64(net, inputs):
    torch.manual_seed(0)
    module = randomize(net().double(), scale=0.3)
    args = tuple(x.double().requires_grad_() for x in inputs())
    assert torch.autograd.gradcheck(module, args)


def test_control_map_gradcheck_and_identity_start():
    torch.manual_seed(0)
    h = ControlMap(n_z=3, n_u=2, width=6).double()
    z, u = torch.randn(5, 3, dtype=torch.float64), torch.rand(5, 2, dtype=torch.float64) * 2 - 1
    assert torch.equal(h.encode(z, u), u) and torch.equal(h.decode(z, u), u)
    randomize(h, scale=0.3)
    assert torch.autograd.gradcheck(h.encode, (z.requires_grad_(), u.requires_grad_()))
    assert torch.autograd.gradcheck(h.decode, (z, u))


def test_control_map_learns_a_bounded_round_trip():
    """Trained on its own losses alone, a bent map becomes invertible and stays in bounds."""
    torch.manual_seed(0)
    h = ControlMap(n_z=4, n_u=1, width=16)
    with torch.no_grad():  # bend the encoder: a state-dependent, nonlinear start
        h.encoder.out.weight.normal_(std=0.3)
    z = torch.randn(128, 4)
    opt = torch.optim.Adam(h.parameters(), lr=5e-3)
    g = torch.Generator().manual_seed(0)
    before = {k: v.item() for k, v in h.losses(z, g).items()}
    for _ in range(200):
        terms = h.losses(z, g)
        loss = sum(terms.values())
        opt.zero_grad()
        loss.backward()
        opt.step()
    u = torch.linspace(-1, 1, 41)[:, None].repeat(64, 1)
    zz = z[:64].repeat_interleave(41, 0)
    with torch.no_grad():
        err = (h.decode(zz, h.encode(zz, u)) - u).abs().max()
    assert before["cycle_u"] > 1e-3 and err < 0.05


def _randomized_cubic_map(n_u: int, seed: int = 0) -> CubicBoundedMap:
    """A cubic map far from its identity start: large random parameters."""
    torch.manual_seed(seed)
    return randomize(CubicBoundedMap(n_z=5, n_u=n_u, width=16, depth=2), scale=3.0, seed=seed,
                     replace=True)


@pytest.mark.parametrize("n_u", [1, 3])
def test_cubic_map_is_exactly_invertible_and_in_the_box_for_any_weights(n_u):
    h = _randomized_cubic_map(n_u)
    z = torch.randn(2000, 5) * 3
    u = torch.rand(2000, n_u) * 2 - 1
    with torch.no_grad():
        v = h.encode(z, u)
        low, high = h.image(z)
        assert float(v.abs().max()) <= 1 and float(low.min()) >= -1 and float(high.max()) <= 1
        assert bool(((v >= low - 1e-6) & (v <= high + 1e-6)).all())
        torch.testing.assert_close(h.decode(z, v), u, atol=2e-4, rtol=0)
        w = low + torch.rand(2000, n_u) * (high - low)  # any point of the image comes back
        torch.testing.assert_close(h.encode(z, h.decode(z, w)), w, atol=2e-5, rtol=0)
    assert h.losses(z) == {}


def test_cubic_map_is_increasing_differentiable_and_starts_as_the_identity():
    h = _randomized_cubic_map(1).double()
    z = torch.randn(50, 5, dtype=torch.float64) * 3
    grid = torch.linspace(-1, 1, 101, dtype=torch.float64)
    v = torch.stack([h.encode(z, g.expand(50, 1)) for g in grid], 1)  # (50, 101, 1)
    assert bool((v.diff(dim=1) > 0).all())
    c, r, a, b = h.parts(z)
    assert bool((a.abs() == 0.24).any() | (r == 0.01).any())  # the clipping is exercised
    u = (torch.rand(6, 1, dtype=torch.float64) * 1.8 - 0.9).requires_grad_()
    zz = torch.randn(6, 5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: h.encode(a, b), (zz, u))
    fresh = CubicBoundedMap(n_z=5, n_u=2, width=16)
    u = torch.rand(8, 2) * 2 - 1
    torch.testing.assert_close(fresh.encode(torch.randn(8, 5), u), u)


def test_cubic_map_goes_through_its_encoder_at_the_four_knots():
    torch.manual_seed(0)
    h = CubicBoundedMap(n_z=5, n_u=2, width=16).double()
    with torch.no_grad():  # a bent encoder of half gain: no parameter needs clipping
        h.gain.fill_(0.5)
        h.encoder.out.weight.normal_(0.0, 0.05)
    z = torch.randn(64, 5, dtype=torch.float64)
    with torch.no_grad():
        c, r, a, b = h.parts(z)
    assert bool(((a.abs() < 0.24) & (b.abs() < 0.24) & (r > 0.01) & (c.abs() + r < 1)).all())
    assert float(a.abs().max()) > 1e-3  # and the map is not simply affine
    with torch.no_grad():
        for s, value in zip((-1.0, 0.0, 0.5, 1.0), h.knot_values(z), strict=True):
            u = torch.full((64, 2), s, dtype=torch.float64)
            torch.testing.assert_close(h.encode(z, u), value)
