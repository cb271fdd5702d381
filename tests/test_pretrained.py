"""Regression tests against the cards of the shipped models: the same windows, the same horizons."""

import numpy as np
import pytest
import torch

from ekm_lite.evaluate import heldout_windows, horizons
from ekm_lite.models import make_model
from ekm_lite.pretrained import (
    PRETRAINED_DIR,
    as_stored,
    available,
    card,
    export,
    load_file,
    load_pretrained,
)

SHIPPED = available()
SUBSET = slice(0, 100)  # recomputed exactly: the first 100 of the card's 1,000 windows


def test_unknown_names_list_what_exists():
    with pytest.raises(ValueError, match="available:"):
        load_pretrained("double_well", "transformer")
    with pytest.raises(ValueError, match="no pretrained model 'pendulum'"):
        load_pretrained("pendulum", "koopman")


def test_double_well_models_ship_within_the_size_budget():
    files = list(PRETRAINED_DIR.glob("double_well_*.pt"))
    assert sum(f.stat().st_size for f in files) < 25 * 2**20


@pytest.mark.parametrize("system, kind", SHIPPED)
def test_card_says_how_the_model_was_made(system, kind):
    info = card(system, kind)
    for key in ("command", "seed", "data", "train_config", "model_config", "wall_time_s",
                "hardware", "stats_eps0.1", "stats_eps0.2", "horizons_eps0.1"):
        assert key in info, key
    assert info["command"].startswith("ekm-lite train")
    assert len(info["horizons_eps0.1"]) == info["windows"]["n_windows"] == 1000
    if kind == "extended":
        assert "control_map" in info


@pytest.mark.parametrize("system, kind", SHIPPED)
def test_horizons_match_the_card(system, kind):
    info = card(system, kind)
    model = load_pretrained(system, kind)
    assert not model.training and next(model.parameters()).device.type == "cpu"
    w = info["windows"]
    windows = heldout_windows(n_windows=w["n_windows"], horizon=w["horizon"],
                              max_history=w["max_history"], seed=w["data_seed"])
    subset = windows.subset(SUBSET)
    for eps in (0.1, 0.2):
        expected = np.asarray(info[f"horizons_eps{eps:g}"])[SUBSET]
        np.testing.assert_array_equal(horizons(model, subset, eps), expected)


def test_as_stored_is_what_loading_the_export_gives(tmp_path):
    torch.manual_seed(0)
    model = make_model("extended", "small", n_z=8, lift_width=16, lift_depth=2, icnn_width=8,
                       map_width=8)
    export(model, tmp_path / "m.pt", {"system": "test"})
    info = {"kind": model.kind, "model_config": model.config.to_dict()}
    loaded = load_file(tmp_path / "m.pt", info)
    stored = as_stored(model)
    for key, value in loaded.state_dict().items():
        torch.testing.assert_close(stored.state_dict()[key], value, rtol=0, atol=0)
    assert not list(tmp_path.glob("*.tmp"))
