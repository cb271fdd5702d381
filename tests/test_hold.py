"""The hold-last floor: the last observed value, every step."""

import numpy as np
import pytest

from ekm_lite.baselines import HoldLast


def test_holds_the_last_value_of_its_column():
    y = np.arange(12.0).reshape(2, 2, 3)[:, -1:]  # (B=2, T+1=1, n_y=3)
    out = HoldLast(column=1, name="b").predict(y, np.zeros((2, 0, 2)), np.zeros((2, 5, 2)))
    assert out.shape == (2, 5, 1)
    assert np.array_equal(out[:, :, 0], np.repeat(y[:, 0, 1:2], 5, axis=1))


def test_rejects_a_missing_column_and_a_long_history():
    with pytest.raises(ValueError, match="column 3"):
        HoldLast(column=3).predict(np.ones((1, 1, 3)), np.zeros((1, 0, 1)), np.zeros((1, 2, 1)))
    with pytest.raises(ValueError, match="history"):
        HoldLast().predict(np.ones((1, 2, 3)), np.zeros((1, 1, 1)), np.zeros((1, 2, 1)))
