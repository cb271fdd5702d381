"""The numpy derivatives of the MPC networks against torch autograd in float64."""

import numpy as np
import pytest
import torch
from torch.func import hessian, jacrev, vmap

from ekm_lite.mpc.derivatives import AffineNet
from ekm_lite.nets.icnn import ICNN
from ekm_lite.nets.mlp import ResidualMLP


def _nets():
    torch.manual_seed(0)
    return [("icnn softplus", ICNN(5, 3, width=8, depth=3).double()),
            ("icnn relu", ICNN(5, 3, width=8, depth=2, activation="relu").double()),
            ("residual mlp", ResidualMLP(5, 3, width=8, depth=3).double())]


@pytest.mark.parametrize("name, net", _nets(), ids=[n for n, _ in _nets()])
def test_values_jacobians_and_weighted_hessians_match_autograd(name, net):
    affine = (AffineNet.from_residual_mlp(net) if isinstance(net, ResidualMLP)
              else AffineNet.from_icnn(net))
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
    torch.manual_seed(1)
    affine = AffineNet.from_icnn(ICNN(4, 6, width=16).double())
    x = np.random.default_rng(0).normal(size=(20, 4))
    w = np.random.default_rng(1).uniform(0, 1, size=(20, 6))
    H = affine.derivatives(x, w)[2]
    assert np.linalg.eigvalsh(H).min() > -1e-12  # convex outputs, non-negative mix
