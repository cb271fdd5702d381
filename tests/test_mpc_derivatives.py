"""The ICNN and decoder as the MPC programs see them, against torch, with randomized weights.

Every cross-check draws all weights at random (the U blocks, W and biases): a freshly built
ICNN has all its non-negative U weights equal, so an export that reorders or transposes U
blocks would still agree with torch. The last tests break an export on purpose and check that
the same comparison catches it.
"""

import numpy as np
import pytest
import torch
from torch.func import hessian, jacrev, vmap

from ekm_lite.mpc._derivatives import AffineNet
from ekm_lite.mpc.networks import icnn_weights
from ekm_lite.nets.icnn import ICNN
from ekm_lite.nets.mlp import ResidualMLP


def randomized(net: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """``net`` in float64 with every parameter drawn at random.

    An ICNN's raw U parameters are drawn from N(-2, 1), so the non-negative weights
    softplus(raw) spread over about 0.05 to 0.3; matrices get N(0, 1 / fan_in), biases N(0, 0.25).
    """
    gen = torch.Generator().manual_seed(seed)
    net = net.double()
    with torch.no_grad():
        for name, p in net.named_parameters():
            noise = torch.randn(p.shape, generator=gen, dtype=torch.float64)
            if name.startswith("U"):
                p.copy_(noise - 2.0)
            elif p.ndim == 2:
                p.copy_(noise / np.sqrt(p.shape[1]))
            else:
                p.copy_(0.5 * noise)
    return net


def _nets():
    return [("icnn softplus", randomized(ICNN(5, 3, width=8, depth=3), 1)),
            ("icnn relu", randomized(ICNN(5, 3, width=8, depth=2, activation="relu"), 2)),
            ("residual mlp", randomized(ResidualMLP(5, 3, width=8, depth=3), 3))]


def _affine(net):
    return (AffineNet.from_residual_mlp(net) if isinstance(net, ResidualMLP)
            else AffineNet.from_icnn(net))


def test_randomized_icnn_weights_are_not_all_equal():
    weights = icnn_weights(_nets()[0][1])
    for U in [*weights["U"], weights["U_out"]]:
        assert U.min() >= 0 and U.std() > 0.1 * U.mean()  # non-negative and spread out


@pytest.mark.parametrize("name, net", _nets(), ids=[n for n, _ in _nets()])
def test_values_jacobians_and_weighted_hessians_match_autograd(name, net):
    affine = _affine(net)
    x = torch.randn(7, 5, dtype=torch.float64)
    w = torch.randn(7, 3, dtype=torch.float64)

    def single(xi):
        return net(xi[None])[0]

    def weighted(xi, wi):
        return (wi * single(xi)).sum()

    y, J, H = affine.derivatives(x.numpy(), w.numpy())
    np.testing.assert_allclose(y, net(x).detach().numpy(), atol=1e-12)
    np.testing.assert_allclose(affine(x.numpy()), y, atol=1e-12)
    np.testing.assert_allclose(J, vmap(jacrev(single))(x).detach().numpy(), atol=1e-12)
    np.testing.assert_allclose(H, vmap(hessian(weighted))(x, w).detach().numpy(), atol=1e-11)
    assert affine.derivatives(x.numpy())[2] is None


def test_icnn_weighted_hessian_is_psd_for_non_negative_weights():
    affine = AffineNet.from_icnn(randomized(ICNN(4, 6, width=16), 4))
    x = np.random.default_rng(0).normal(size=(20, 4))
    w = np.random.default_rng(1).uniform(0, 1, size=(20, 6))
    H = affine.derivatives(x, w)[2]
    assert np.abs(H).max() > 1e-3  # curved: the test has something to check
    assert np.linalg.eigvalsh(H).min() > -1e-12  # convex outputs, non-negative mix


@pytest.mark.parametrize("activation", ["softplus", "relu"])
def test_icnn_exports_match_torch(activation):
    cp = pytest.importorskip("cvxpy")
    ca = pytest.importorskip("casadi")
    from ekm_lite.mpc.networks import icnn_casadi, icnn_cvxpy

    net = randomized(ICNN(5, 3, width=8, depth=3, activation=activation), 5)
    weights = icnn_weights(net)
    x = torch.randn(6, 5, dtype=torch.float64)
    expected = net(x).detach().numpy()
    np.testing.assert_allclose(AffineNet.from_icnn(net)(x.numpy()), expected, atol=1e-12)
    var = cp.Variable(5)
    expr = icnn_cvxpy(weights, var)
    assert expr.is_convex()
    sym = ca.SX.sym("x", 5)
    f = ca.Function("f", [sym], [icnn_casadi(weights, sym)])
    for row, want in zip(x.numpy(), expected, strict=True):
        var.value = row
        np.testing.assert_allclose(expr.value, want, atol=1e-9)
        np.testing.assert_allclose(np.asarray(f(row)).ravel(), want, atol=1e-12)


def _reversed_blocks(U: np.ndarray, width: int) -> np.ndarray:
    """U with its per-layer column blocks in reverse order (an export's plausible bug)."""
    blocks = [U[:, j:j + width] for j in range(0, U.shape[1], width)]
    return np.hstack(blocks[::-1])


@pytest.mark.parametrize("fresh", [True, False], ids=["fresh weights", "randomized weights"])
def test_a_wrong_export_is_caught_only_with_randomized_weights(fresh):
    ca = pytest.importorskip("casadi")
    from ekm_lite.mpc.networks import icnn_casadi

    net = ICNN(5, 3, width=8, depth=3).double() if fresh else randomized(
        ICNN(5, 3, width=8, depth=3), 6)
    weights = icnn_weights(net)
    broken = {**weights, "U": [_reversed_blocks(U, 8) for U in weights["U"]],
              "U_out": _reversed_blocks(weights["U_out"], 8)}
    sym = ca.SX.sym("x", 5)
    f = ca.Function("f", [sym], [icnn_casadi(broken, sym)])
    x = np.random.default_rng(0).normal(size=(6, 5))
    error = np.abs(np.vstack([np.asarray(f(row)).ravel() for row in x])
                   - net(torch.as_tensor(x)).detach().numpy()).max()
    if fresh:  # all U weights equal: the broken export is indistinguishable
        assert error < 1e-12
    else:
        assert error > 1e-3


def test_a_wrong_affine_graph_is_caught():
    net = randomized(ICNN(5, 3, width=8, depth=3), 7)
    good = AffineNet.from_icnn(net)
    layers = [good.layers[0]] + [  # reverse the hidden blocks each layer reads
        (np.hstack([A[:, :5], _reversed_blocks(A[:, 5:], 8)]), b) for A, b in good.layers[1:]]
    broken = AffineNet(tuple(layers), good.out, good.activation)
    x = np.random.default_rng(1).normal(size=(6, 5))
    want = net(torch.as_tensor(x)).detach().numpy()
    assert np.abs(good(x) - want).max() < 1e-12
    assert np.abs(broken(x) - want).max() > 1e-3
