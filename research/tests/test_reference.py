"""The unstructured reference of ``research/quadruped_reference.py``: a step model trained by
the library's trainer, with or without a lift.

Part of the research record: written against commit dcf32cd (see ``research/README.md``), not
collected by the main ``pytest`` run (``testpaths = ["tests"]``).
"""

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ekm_lite.systems import DoubleWell
from ekm_lite.train import TrainConfig, train

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # research/
from quadruped_reference import MLPStepModel, StepConfig, build  # noqa: E402


def step_model(n_z: int) -> MLPStepModel:
    torch.manual_seed(0)  # the double well observes x alone: head x, the observed quantity
    return MLPStepModel(StepConfig(n_y=1, n_u=1, head=("x",), n_z=n_z, observed_head=1,
                                   history=1, lift_width=16, lift_depth=1, step_width=16,
                                   step_depth=1))


def test_without_a_lift_an_untrained_model_holds_the_last_observation():
    model = step_model(n_z=1).eval()
    assert model.lift_net is None
    y, u, uf = np.random.default_rng(0).normal(size=(4, 2, 1)), np.zeros((4, 1, 1)), \
        np.zeros((4, 6, 1))
    prediction = model.predict(y, u, uf)  # (4, 6, 1): f starts at zero, so z' = z
    np.testing.assert_allclose(prediction, np.repeat(y[:, -1:], 6, 1), rtol=1e-6)


@pytest.mark.parametrize("n_z", [1, 4])  # no lift; a lift to 4 (x and 3 learned coordinates)
def test_a_trained_checkpoint_rebuilds_the_same_model(tmp_path, n_z):
    data = DoubleWell().dataset(n_steps=2_000, n_chains=2, cache=False, progress=False)
    checkpoint = tmp_path / "reference.ckpt"
    result = train(step_model(n_z), data, TrainConfig(steps=3, batch=8, rollout_start=2,
                                                      rollout_end=3), checkpoint=checkpoint,
                   progress=False)
    rebuilt = build(torch.load(checkpoint, weights_only=False)).eval()
    y, u = data.y[:3, 5:7], data.u[:3, 5:6]  # (3, 2, 1), (3, 1, 1)
    uf = data.u[:3, 6:11]  # (3, 5, 1)
    np.testing.assert_allclose(rebuilt.predict(y, u, uf), result.model.predict(y, u, uf))


def test_a_run_of_a_kind_outside_the_library_resumes(tmp_path):
    data = DoubleWell().dataset(n_steps=2_000, n_chains=2, cache=False, progress=False)
    checkpoint = tmp_path / "reference.ckpt"
    config = TrainConfig(steps=3, batch=8, rollout_start=2, rollout_end=3)
    train(step_model(4), data, config, checkpoint=checkpoint, progress=False, stop_at=2)
    assert torch.load(checkpoint, weights_only=False)["step"] == 2
    result = train(step_model(4), data, config, checkpoint=checkpoint, progress=False)
    assert [entry["step"] for entry in result.log][-1] == 3
    assert torch.load(checkpoint, weights_only=False)["step"] == 3
