import pytest
import torch

from ekm_lite.nets import ICNN, ControlMap, ResidualMLP


def randomized(net: torch.nn.Module, scale: float = 1.0, seed: int = 0) -> torch.nn.Module:
    """Perturb every parameter so the checks do not rely on the initialization."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g, dtype=p.dtype))
    return net


@pytest.mark.parametrize("activation", ["softplus", "relu"])
@pytest.mark.parametrize("depth", [1, 2, 3])
def test_icnn_is_convex_along_random_segments_in_all_inputs(activation, depth):
    torch.manual_seed(depth)
    g = randomized(ICNN(6, 4, width=32, depth=depth, activation=activation).double())
    a, b = torch.randn(2, 2000, 6, dtype=torch.float64) * 3
    lam = torch.rand(2000, 1, dtype=torch.float64)
    with torch.no_grad():
        mid = g(lam * a + (1 - lam) * b)
        chord = lam * g(a) + (1 - lam) * g(b)
    assert (mid <= chord + 1e-9).all()
    # and the network is not merely affine: strict convexity shows somewhere
    assert (chord - mid).max() > 1e-3


def test_icnn_hidden_weights_stay_nonnegative_under_any_parameters():
    g = randomized(ICNN(3, 2, width=8, depth=3), scale=10.0)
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
    module = randomized(net().double(), scale=0.3)
    args = tuple(x.double().requires_grad_() for x in inputs())
    assert torch.autograd.gradcheck(module, args)


def test_control_map_gradcheck_and_identity_start():
    torch.manual_seed(0)
    h = ControlMap(n_z=3, n_u=2, width=6).double()
    z, u = torch.randn(5, 3, dtype=torch.float64), torch.rand(5, 2, dtype=torch.float64) * 2 - 1
    assert torch.equal(h.encode(z, u), u) and torch.equal(h.decode(z, u), u)
    randomized(h, scale=0.3)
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
