from pathlib import Path

import numpy as np
import pytest
import torch
from problems import tiny_model as _tiny_model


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
    """A factory: ``tiny_model(kind, seed=0, u_box=None, **overrides)``, the same as
    :func:`problems.tiny_model` (see there); kept as a fixture for the test files that use it."""
    return _tiny_model


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    """One torch thread: the suite runs beside training runs on a 2-core machine, where a
    second thread only contends (one test ran 8x slower with two)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(autouse=True, scope="session")
def _shipped_weights_untouched():
    """No test may write into the package's shipped weights and cards."""
    folder = Path(__file__).resolve().parents[1] / "ekm_lite" / "pretrained"
    before = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    yield
    after = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    assert after == before, "a test changed ekm_lite/pretrained/ (an export that was not " \
                            "redirected to a temporary folder)"
