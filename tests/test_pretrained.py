"""Regression tests against the cards of the shipped models: the same windows, the same horizons."""

import numpy as np
import pytest
import torch

from ekm_lite.data import TrajectorySet, make_windows
from ekm_lite.evaluate import WINDOWS_PER_CHAIN, heldout_windows, horizons, predict_windows
from ekm_lite.metrics import valid_horizon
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
SUBSET = slice(0, 100)  # double well: the first 100 of the card's 1,000 windows, exactly
BORDERLINE = 0.01  # a horizon may differ from its card's by one step only within 1% of eps


def card_eps(info: dict) -> list[float]:
    return info.get("eps", [0.1, 0.2])  # the first double-well cards predate the key


def card_windows(system: str, info: dict):
    """The card's windows to recompute, and which of the card's windows they are."""
    w = info["windows"]
    if system.startswith("double_well"):  # double_well and double_well_control
        windows = heldout_windows(n_windows=w["n_windows"], horizon=w["horizon"],
                                  max_history=w["max_history"], seed=w["data_seed"])
        return windows.subset(SUBSET), SUBSET
    # the quadruped: only the first held-out chain is simulated again (its 20 windows)
    pytest.importorskip("pybullet", reason="the quadruped's card windows are simulated with "
                        "pybullet: pip install 'ekm_lite[sim]'")
    from ekm_lite.systems import Quadruped

    n_chains = w["n_windows"] // WINDOWS_PER_CHAIN
    length = WINDOWS_PER_CHAIN * (w["max_history"] + w["horizon"] + 1)
    sim = Quadruped.from_params(info["data"])  # the simulator the model was trained on
    traj = sim.dataset_chain(0, n_steps=n_chains * length, n_chains=n_chains,
                                     seed=w["data_seed"])
    chain = TrajectorySet(traj.y[None], traj.u[None],
                          traj.com[None, :, None].astype(np.float32), ("com_height",))
    return (make_windows(chain, history=w["max_history"], horizon=w["horizon"]),
            slice(0, WINDOWS_PER_CHAIN))


def test_unknown_names_list_what_exists():
    with pytest.raises(ValueError, match="available:"):
        load_pretrained("double_well", "transformer")
    with pytest.raises(ValueError, match="no pretrained model 'pendulum'"):
        load_pretrained("pendulum", "koopman")


@pytest.mark.parametrize("system", ["double_well", "quadruped"])
def test_models_of_each_system_ship_within_the_size_budget(system):
    files = list(PRETRAINED_DIR.glob(f"{system}_*.pt"))
    assert sum(f.stat().st_size for f in files) < 25 * 2**20


@pytest.mark.parametrize("system, kind", SHIPPED)
def test_card_says_how_the_model_was_made(system, kind):
    info = card(system, kind)
    eps = card_eps(info)
    for key in ("command", "seed", "data", "train_config", "model_config", "wall_time_s",
                "hardware", *(f"stats_eps{e:g}" for e in eps),
                *(f"horizons_eps{e:g}" for e in eps)):
        assert key in info, key
    assert info["command"].startswith("ekm-lite train")
    for e in eps:
        assert len(info[f"horizons_eps{e:g}"]) == info["windows"]["n_windows"] >= 400
    if kind == "extended":
        assert "control_map" in info


@pytest.mark.parametrize("system, kind", SHIPPED)
def test_horizons_match_the_card(system, kind):
    info = card(system, kind)
    model = load_pretrained(system, kind)
    assert not model.training and next(model.parameters()).device.type == "cpu"
    subset, which = card_windows(system, info)
    prediction = predict_windows(model, subset)  # one rollout for every tolerance
    truth = subset.head[..., : prediction.shape[-1]]
    error = np.abs(prediction - truth).max(-1)  # (B, n)
    for eps in card_eps(info):
        expected = np.asarray(info[f"horizons_eps{eps:g}"])[which]
        got = valid_horizon(prediction, truth, eps)
        # float32 rollouts differ in their last bits between CPUs and thread counts: a window
        # may differ by one step, but only where the error sits on the tolerance's edge
        for k in np.flatnonzero(got != expected):
            step = min(got[k], expected[k])
            assert abs(int(got[k]) - int(expected[k])) == 1 and \
                abs(error[k, step] - eps) <= BORDERLINE * eps, (
                    f"window {k}: horizon {got[k]}, card {expected[k]}, error "
                    f"{error[k, step]:.6g} at step {step} (eps {eps:g})")


def test_as_stored_is_what_loading_the_export_gives(tmp_path, tiny_model):
    model = tiny_model("extended")
    export(model, tmp_path / "m.pt", {"system": "test"})
    info = {"kind": model.kind, "model_config": model.config.to_dict()}
    loaded = load_file(tmp_path / "m.pt", info)
    stored = as_stored(model)
    for key, value in loaded.state_dict().items():
        torch.testing.assert_close(stored.state_dict()[key], value, rtol=0, atol=0)
    assert not list(tmp_path.glob("*.tmp"))


def test_training_table_has_a_row_per_shipped_model():
    from ekm_lite.pretrained import shipped, training_table

    for system in {s for s, _ in SHIPPED}:
        lines = training_table(system).splitlines()
        assert len(lines) == 2 + len(shipped(system))
        for kind, line in zip(shipped(system), lines[2:], strict=True):
            info = card(system, kind)
            stages = info.get("earlier_stages", [])
            total = info["train_config"]["steps"] + sum(s["step"] for s in stages)
            assert f"| {total:,}" + (f" in {1 + len(stages)} stages |" if stages else " |") in line
            assert f"| {info['data']['n_steps']:,} |" in line


def test_training_table_says_when_a_staged_time_is_the_last_stage_only(monkeypatch):
    import ekm_lite.pretrained as pretrained

    staged = {"data": {"n_steps": 1000}, "hardware": "cpu", "wall_time_s": 120.0,
              "train_config": {"steps": 10, "rollout_start": 1, "rollout_end": 5},
              "earlier_stages": [{"step": 30, "wall_time": None}]}  # no clock: no total
    monkeypatch.setattr(pretrained, "shipped", lambda system: ["koopman"])
    monkeypatch.setattr(pretrained, "card", lambda system, kind: staged)
    row = pretrained.training_table("toy").splitlines()[2]
    assert "| 40 in 2 stages |" in row and "| 2 min (last stage) |" in row
    staged["wall_time_total_s"] = 600.0
    assert "| 10 min |" in pretrained.training_table("toy").splitlines()[2]


def test_a_shipped_model_rebuilt_as_a_checkpoint_predicts_the_same(tmp_path):
    from ekm_lite.cli import earlier_stages
    from ekm_lite.pretrained import write_checkpoint
    from ekm_lite.train import build_from_checkpoint

    info = card("double_well", "extended")
    path = write_checkpoint("double_well", "extended", tmp_path / "shipped.ckpt")
    state = torch.load(path, weights_only=False)
    assert state["extra"]["command"] == info["command"]
    windows = heldout_windows().subset(np.arange(20))
    np.testing.assert_array_equal(horizons(build_from_checkpoint(state), windows, 0.1),
                                  horizons(load_pretrained("double_well", "extended"), windows,
                                           0.1))
    # a fine-tune of it lists the rebuilt stage, then every stage of the shipped card
    child = tmp_path / "child.ckpt"
    torch.save({"extra": {"init": {"checkpoint": str(path), "command": "fine-tune"}}}, child)
    stages = earlier_stages(child)
    assert [s["command"] for s in stages[1:]] == [s["command"] for s in
                                                  info.get("earlier_stages", [])]


def test_a_variant_is_named_by_its_kind_and_rebuilt_where_its_command_wrote_it(tmp_path,
                                                                               monkeypatch):
    from ekm_lite import pretrained

    assert pretrained._split("double_well_extended_autoencoder") == ("double_well",
                                                                     "extended_autoencoder")
    assert pretrained._split("double_well_control_convex") == ("double_well_control", "convex")
    info = card("double_well", "extended_autoencoder")
    assert info["kind"] == "extended" and info["model_config"]["control_map"] == "autoencoder"
    monkeypatch.setattr(pretrained, "card", lambda system, kind: {
        **info, "command": f"ekm-lite train double-well --checkpoint-dir {tmp_path}"})
    path = pretrained.write_checkpoint("double_well", "extended_autoencoder")
    assert path == tmp_path / "double_well_extended.ckpt"  # the model class's file name
