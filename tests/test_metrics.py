import numpy as np
import pytest

from ekm_lite.metrics import HorizonTable, _horizon_stats, valid_horizon


def test_valid_horizon_counts_leading_steps():
    truth = np.zeros((4, 5))
    pred = np.array([
        [0.0, 0.0, 0.0, 0.0, 0.0],  # never misses -> window length
        [0.2, 0.0, 0.0, 0.0, 0.0],  # first step misses -> 0
        [0.0, 0.1, 0.11, 0.0, 0.0],  # eps itself is valid, the third step misses -> 2
        [0.0, 0.0, 0.0, 0.0, 0.5],  # -> 4
    ])
    np.testing.assert_array_equal(valid_horizon(pred, truth, 0.1), [5, 0, 2, 4])


def test_nan_and_inf_predictions_are_misses():
    pred = np.array([[0.0, np.nan, 0.0], [0.0, 0.0, np.inf]])
    np.testing.assert_array_equal(valid_horizon(pred, np.zeros((2, 3)), 0.1), [1, 2])


def test_every_output_must_be_within_eps():
    truth = np.zeros((1, 3, 2))
    pred = np.array([[[0.0, 0.0], [0.0, 0.3], [0.0, 0.0]]])
    assert valid_horizon(pred, truth, 0.1)[0] == 1


def test_errors():
    with pytest.raises(ValueError, match="differ in shape"):
        valid_horizon(np.zeros((2, 3)), np.zeros((2, 4)), 0.1)
    with pytest.raises(ValueError, match="eps must be positive"):
        valid_horizon(np.zeros((2, 3)), np.zeros((2, 3)), 0.0)
    with pytest.raises(ValueError, match="truth contains"):
        valid_horizon(np.zeros((2, 3)), np.full((2, 3), np.nan), 0.1)
    with pytest.raises(ValueError, match="at least one"):
        _horizon_stats([])


def test_stats_and_table():
    stats = _horizon_stats([1, 2, 3, 4, 100])
    assert stats == {"median": 3.0, "mean": 22.0, "q25": 2.0, "q75": 4.0, "n": 5}
    table = str(HorizonTable({"model": {0.1: stats}}))
    assert "| model | 3.0 / 22.0 / 2-4 |" in table


def test_markdown_tables_escape_cell_separators_and_check_row_lengths():
    from ekm_lite.tables import markdown_table

    table = markdown_table(["task", "cost"], [["A: well to well, |u| <= 1", 89.12]])
    body = table.splitlines()[2]
    # an unescaped | would split the task's cell: count the separators that are not escaped
    assert body.replace("\\|", "").count("|") == 3
    assert "\\|u\\|" in body
    with pytest.raises(ValueError, match="row 0 has 1 cells"):
        markdown_table(["a", "b"], [["only one"]])
