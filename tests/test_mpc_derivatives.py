"""The ICNN and decoder as the MPC programs see them, against torch, with randomized weights.

The library reads a network once, into an ``AffineNet`` (numpy values and closed-form
derivatives for IPOPT), and writes that graph into cvxpy for the CCP; the tests' CasADi
writers (``tests/_mpc_oracle.py``) read the torch modules directly. Every cross-check draws all
weights at random (the U blocks, W and biases): a freshly built ICNN has all its non-negative U
weights equal, so an export that reorders or transposes U blocks would still agree with torch.
The last test breaks an export on purpose and checks that the same comparison catches it.
"""

import numpy as np
import pytest
import torch
from problems import randomize
from torch.func import hessian, jacrev, vmap

from ekm_lite.mpc._derivatives import AffineNet
from ekm_lite.nets.icnn import ICNN
from ekm_lite.nets.mlp import ResidualMLP


def randomized(net: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """``net`` in float64 with every parameter moved by 0.5 N(0, 1) (the shared randomizer).

    An ICNN's raw U parameters start near log(1 / fan_in), about -3 here, so the non-negative
    weights softplus(raw) spread over about 0.02 to 0.15 instead of sharing one value.
    """
    return randomize(net.double(), scale=0.5, seed=seed)


def _nets():
    return [("icnn softplus", randomized(ICNN(5, 3, width=8, depth=3), 1)),
            ("icnn relu", randomized(ICNN(5, 3, width=8, depth=2, activation="relu"), 2)),
            ("residual mlp", randomized(ResidualMLP(5, 3, width=8, depth=3), 3))]


def _affine(net):
    return (AffineNet.from_residual_mlp(net) if isinstance(net, ResidualMLP)
            else AffineNet.from_icnn(net))


def test_randomized_icnn_weights_are_not_all_equal():
    net = _nets()[0][1]
    for raw in [*net.U, net.U_out]:
        U = net.positive(raw).detach().numpy()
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

    lin = affine.linearize(x.numpy())
    y, J, H = lin.value, lin.jacobian, affine.hessian(lin, w.numpy())
    np.testing.assert_allclose(y, net(x).detach().numpy(), atol=1e-12)
    np.testing.assert_allclose(affine(x.numpy()), y, atol=1e-12)
    np.testing.assert_allclose(J, vmap(jacrev(single))(x).detach().numpy(), atol=1e-12)
    np.testing.assert_allclose(H, vmap(hessian(weighted))(x, w).detach().numpy(), atol=1e-11)


def test_icnn_weighted_hessian_is_psd_for_non_negative_weights():
    affine = AffineNet.from_icnn(randomized(ICNN(4, 6, width=16), 4))
    x = np.random.default_rng(0).normal(size=(20, 4))
    w = np.random.default_rng(1).uniform(0, 1, size=(20, 6))
    H = affine.hessian(affine.linearize(x), w)
    assert np.abs(H).max() > 1e-3  # curved: the test has something to check
    assert np.linalg.eigvalsh(H).min() > -1e-12  # convex outputs, non-negative mix


@pytest.mark.parametrize("activation", ["softplus", "relu"])
def test_icnn_exports_match_torch(activation):
    cp = pytest.importorskip("cvxpy")
    ca = pytest.importorskip("casadi")
    from _mpc_oracle import icnn_casadi

    from ekm_lite.mpc._ccp import icnn_cvxpy

    net = randomized(ICNN(5, 3, width=8, depth=3, activation=activation), 5)
    x = torch.randn(6, 5, dtype=torch.float64)
    expected = net(x).detach().numpy()
    affine = AffineNet.from_icnn(net)
    np.testing.assert_allclose(affine(x.numpy()), expected, atol=1e-12)
    var = cp.Variable(5)
    expr = icnn_cvxpy(affine, var)
    assert expr.is_convex()
    sym = ca.SX.sym("x", 5)
    f = ca.Function("f", [sym], [icnn_casadi(net, sym)])
    for row, want in zip(x.numpy(), expected, strict=True):
        var.value = row
        np.testing.assert_allclose(expr.value, want, atol=1e-9)
        np.testing.assert_allclose(np.asarray(f(row)).ravel(), want, atol=1e-12)


def _reversed_blocks(U: np.ndarray, width: int) -> np.ndarray:
    """U with its per-layer column blocks in reverse order (an export's plausible bug)."""
    blocks = [U[:, j:j + width] for j in range(0, U.shape[1], width)]
    return np.hstack(blocks[::-1])


def test_a_decoder_written_into_casadi_matches_torch():
    ca = pytest.importorskip("casadi")
    from _mpc_oracle import mlp_casadi

    net = randomized(ResidualMLP(5, 3, width=8, depth=3), 8)
    sym = ca.SX.sym("x", 5)
    f = ca.Function("f", [sym], [mlp_casadi(net, sym)])
    x = np.random.default_rng(2).normal(size=(6, 5))
    np.testing.assert_allclose(np.vstack([np.asarray(f(row)).ravel() for row in x]),
                               net(torch.as_tensor(x)).detach().numpy(), atol=1e-12)


@pytest.mark.parametrize("fresh", [True, False], ids=["fresh weights", "randomized weights"])
def test_a_wrong_affine_graph_is_caught_only_with_randomized_weights(fresh):
    net = ICNN(5, 3, width=8, depth=3).double() if fresh else randomized(
        ICNN(5, 3, width=8, depth=3), 7)
    good = AffineNet.from_icnn(net)
    layers = [good.layers[0]] + [  # reverse the hidden blocks each layer reads
        (np.hstack([A[:, :5], _reversed_blocks(A[:, 5:], 8)]), b) for A, b in good.layers[1:]]
    broken = AffineNet(tuple(layers), good.out, good.activation)
    x = np.random.default_rng(1).normal(size=(6, 5))
    want = net(torch.as_tensor(x)).detach().numpy()
    assert np.abs(good(x) - want).max() < 1e-12
    error = np.abs(broken(x) - want).max()
    if fresh:  # all U weights equal: the broken graph is indistinguishable
        assert error < 1e-12
    else:
        assert error > 1e-3
