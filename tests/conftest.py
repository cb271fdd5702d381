import numpy as np
import pytest
import torch

from ekm_lite.models import make_model

#: The sizes of :func:`tiny_model`: every kind, then what each kind adds.
TINY_SIZES = {"n_z": 8, "lift_width": 16, "lift_depth": 2}
TINY_KIND_SIZES = {"koopman": {}, "convex": {"icnn_width": 8},
                   "extended": {"icnn_width": 8, "map_width": 8}}


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    """Tests never touch the user's data cache.

    Session-scoped, so that it is set before any module-scoped fixture runs (pytest sets up
    fixtures of wider scope first: a function-scoped one came too late for them).
    """
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("EKM_LITE_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
        yield


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def tiny_model():
    """A factory: ``tiny_model(kind, **overrides)`` builds a fresh model of ``kind`` ("koopman",
    "convex" or "extended"), float32, in eval mode, with torch seeded first (``seed``, 0 by
    default) so that the same call gives the same weights.

    The sizes are :data:`TINY_SIZES` and :data:`TINY_KIND_SIZES`; ``overrides`` change any
    config field (``n_y``, ``history``, ``control_map``, ...). ``u_box=5.0`` sets the control
    box to [-5, 5] (the double well's) without fitting the rest of the normalization; by default
    the box is the model's own [-1, 1] (``train`` fits the normalization to its data anyway).
    """

    def build(kind: str, seed: int = 0, u_box: float | None = None, **overrides):
        torch.manual_seed(seed)
        model = make_model(kind, "small", **{**TINY_SIZES, **TINY_KIND_SIZES[kind], **overrides})
        if u_box is not None:
            model.u_low.fill_(-u_box)
            model.u_high.fill_(u_box)
        return model.float().eval()

    return build
