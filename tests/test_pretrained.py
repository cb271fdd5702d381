"""Regression tests against the cards of the shipped models: the same windows, the same horizons."""

import json
import shlex

import numpy as np
import pytest
import torch
from problems import tiny_model

from ekm_lite import cli
from ekm_lite._registry import SYSTEMS
from ekm_lite.checkpoint import _earlier_stages, _write_checkpoint, load_checkpoint
from ekm_lite.data import TrajectorySet, _heldout_layout, _make_windows
from ekm_lite.evaluate import heldout_windows, horizons
from ekm_lite.metrics import _horizon_stats, valid_horizon
from ekm_lite.models import make_model
from ekm_lite.pretrained import (
    _PRETRAINED_DIR,
    _as_stored,
    _available,
    _card,
    _export,
    _load_file,
    load_pretrained,
)
from ekm_lite.train import TrainConfig

SHIPPED = _available()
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
    # the quadruped: only the first held-out chain is simulated again (its windows)
    pytest.importorskip("pybullet", reason="the quadruped's card windows are simulated with "
                        "pybullet: pip install 'ekm_lite[sim]'")
    from ekm_lite.systems import Quadruped

    layout = _heldout_layout("quadruped", w["n_windows"], w["horizon"], w["max_history"],
                             w["data_seed"])
    sim = Quadruped.from_params(info["data"])  # the simulator the model was trained on
    traj = sim.dataset_chain(0, n_steps=layout.n_chains * layout.chain_length,
                             n_chains=layout.n_chains, seed=layout.seed)
    chain = TrajectorySet(traj.y[None], traj.u[None],
                          traj.com[None, :, None].astype(np.float32), ("com_height",))
    windows = _make_windows(chain, history=layout.max_history, horizon=layout.horizon)
    return windows, slice(0, len(windows.head))


def test_unknown_names_list_what_exists():
    with pytest.raises(ValueError, match="available:"):
        load_pretrained("double_well", "transformer")
    with pytest.raises(ValueError, match="no pretrained model 'pendulum'"):
        load_pretrained("pendulum", "koopman")


@pytest.mark.parametrize("system", ["double_well", "quadruped"])
def test_models_of_each_system_ship_within_the_size_budget(system):
    files = list(_PRETRAINED_DIR.glob(f"{system}_*.pt"))
    assert sum(f.stat().st_size for f in files) < 25 * 2**20


#: Options of the tuning record that old cards store, at the values no shipped model changed.
RETIRED = {"warmup_steps": 0, "polish_steps": 0, "polish_weight": 100.0, "head_discount": 1.0,
           "average_decay": 0.0}


def _data_params(entry, n_steps: int, n_chains: int, monkeypatch) -> dict:
    """The ``params`` a double-well system's data function gives its data, without simulating:
    the cache is stubbed to return zeros of the right shapes."""
    import ekm_lite.systems.double_well as double_well

    def stub(params, make):
        c = params["n_chains"] if "n_chains" in params else 1
        L = params["n_steps"] // c
        return TrajectorySet(np.zeros((c, L + 1, 1)), np.zeros((c, L, 1)),
                             np.zeros((c, L + 1, 2)), ("x", "v"), params)

    for name in ("cached", "_cached"):
        if hasattr(double_well, name):
            monkeypatch.setattr(double_well, name, stub)
    return json.loads(json.dumps(entry.data(n_steps, 1, n_chains).params))  # as JSON stores it


@pytest.mark.parametrize("system, kind", SHIPPED)
def test_card_says_how_the_model_was_made(system, kind, monkeypatch):
    info = _card(system, kind)
    words = shlex.split(info["command"])
    assert words[:2] == ["ekm-lite", "train"]
    args = cli._parser().parse_args(words[1:])
    entry = SYSTEMS[args.system]
    assert entry.name == system and info["system"] == system and info["kind"] == args.model
    # the command's flags give the training config the card stores
    stored = dict(info["train_config"])
    for name, default in RETIRED.items():
        assert stored.pop(name, default) == default, name
    assert cli._train_config(args) == TrainConfig.from_dict(stored)
    assert info["seed"] == args.seed == stored.get("seed", 0)
    # ... and the model config (the sizes n_y, n_u are the data's)
    config = info["model_config"]
    built = make_model(args.model, args.config, n_y=config["n_y"], n_u=config["n_u"],
                       head=tuple(args.head or entry.head), **cli._overrides(args.set))
    assert type(built.config)(**config).to_dict() == built.config.to_dict()
    # the data are what the system's data function makes of the command's sizes
    assert (info["data"]["n_steps"], info["data"]["seed"]) == (args.data_steps, 0)
    if system.startswith("double_well"):
        assert info["data"] == _data_params(entry, args.data_steps, args.data_chains,
                                            monkeypatch)
    else:
        from ekm_lite.systems import Quadruped

        sim = Quadruped()  # the simulator of today's defaults
        expected = json.loads(json.dumps({**sim.params(), "n_chains": args.data_chains,
                                          "u_max": sim.u_max}))
        assert {k: info["data"][k] for k in expected} == expected
    # the horizons: per window, on the system's held-out layout, and their statistics
    layout = _heldout_layout("double_well" if system.startswith("double_well") else system)
    assert info["windows"] == {"n_windows": layout.n_windows, "horizon": layout.horizon,
                               "max_history": layout.max_history, "data_seed": layout.seed}
    for eps in card_eps(info):
        h = np.asarray(info[f"horizons_eps{eps:g}"])
        assert h.shape == (layout.n_windows,) and 0 <= h.min() and h.max() <= layout.horizon
        assert info[f"stats_eps{eps:g}"] == pytest.approx(_horizon_stats(h), rel=1e-12)
    if kind.startswith("extended"):
        errors = info["control_map"]
        assert set(errors) == {"roundtrip_u_max_pct", "roundtrip_u_rms_pct",
                               "roundtrip_v_max_pct", "roundtrip_v_rms_pct",
                               "out_of_bounds_max_pct"}
        assert all(np.isfinite(v) and v >= 0 for v in errors.values()), errors
        for side in ("u", "v"):
            assert errors[f"roundtrip_{side}_rms_pct"] <= errors[f"roundtrip_{side}_max_pct"]
        if config.get("control_map") == "bounded_cubic":
            assert errors["out_of_bounds_max_pct"] == 0  # bounded by construction


@pytest.mark.parametrize("system, kind", SHIPPED)
def test_horizons_match_the_card(system, kind):
    info = _card(system, kind)
    model = load_pretrained(system, kind)
    assert not model.training and next(model.parameters()).device.type == "cpu"
    subset, which = card_windows(system, info)
    prediction = subset.predict(model)  # one rollout for every tolerance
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


def test_as_stored_is_what_loading_the_export_gives(tmp_path):
    model = tiny_model("extended")
    _export(model, tmp_path / "m.pt", {"system": "test"})
    info = {"kind": model.kind, "model_config": model.config.to_dict()}
    loaded = _load_file(tmp_path / "m.pt", info)
    stored = _as_stored(model)
    for key, value in loaded.state_dict().items():
        torch.testing.assert_close(stored.state_dict()[key], value, rtol=0, atol=0)
    assert not list(tmp_path.glob("*.tmp"))


def test_training_table_has_a_row_per_shipped_model():
    from ekm_lite.pretrained import _shipped, _training_table

    for system in {s for s, _ in SHIPPED}:
        lines = _training_table(system).splitlines()
        assert len(lines) == 2 + len(_shipped(system))
        for kind, line in zip(_shipped(system), lines[2:], strict=True):
            info = _card(system, kind)
            stages = info.get("earlier_stages", [])
            total = info["train_config"]["steps"] + sum(s["step"] for s in stages)
            assert f"| {total:,}" + (f" in {1 + len(stages)} stages |" if stages else " |") in line
            assert f"| {info['data']['n_steps']:,} |" in line


def test_training_table_says_when_a_staged_time_is_the_last_stage_only(monkeypatch):
    import ekm_lite.pretrained as pretrained

    staged = {"data": {"n_steps": 1000}, "hardware": "cpu", "wall_time_s": 120.0,
              "train_config": {"steps": 10, "rollout_start": 1, "rollout_end": 5},
              "earlier_stages": [{"step": 30, "wall_time": None}]}  # no clock: no total
    monkeypatch.setattr(pretrained, "_shipped", lambda system: ["koopman"])
    monkeypatch.setattr(pretrained, "_card", lambda system, kind: staged)
    row = pretrained._training_table("toy").splitlines()[2]
    assert "| 40 in 2 stages |" in row and "| 2 min (last stage) |" in row
    staged["wall_time_total_s"] = 600.0
    assert "| 10 min |" in pretrained._training_table("toy").splitlines()[2]


def test_a_shipped_model_rebuilt_as_a_checkpoint_predicts_the_same(tmp_path):
    info = _card("double_well", "extended")
    path = _write_checkpoint("double_well", "extended", tmp_path / "shipped.ckpt")
    model, state = load_checkpoint(path)
    assert state["extra"]["command"] == info["command"]
    assert state["step"] == info["train_config"]["steps"]
    windows = heldout_windows(n_windows=20).subset(np.arange(20))
    np.testing.assert_array_equal(horizons(model, windows, 0.1),
                                  horizons(load_pretrained("double_well", "extended"), windows,
                                           0.1))
    # a fine-tune of it lists the rebuilt stage, then every stage of the shipped card
    child = tmp_path / "child.ckpt"
    torch.save({**torch.load(path, weights_only=False),
                "extra": {"init": {"checkpoint": str(path), "command": "fine-tune"}}}, child)
    stages = _earlier_stages(child)
    assert stages[0]["command"] == "fine-tune"
    assert [s["command"] for s in stages[1:]] == [s["command"] for s in
                                                  info.get("earlier_stages", [])]


def test_a_variant_is_named_by_its_kind_and_rebuilt_where_its_command_wrote_it(tmp_path,
                                                                               monkeypatch):
    from ekm_lite import pretrained

    assert pretrained._split("double_well_extended_autoencoder") == ("double_well",
                                                                     "extended_autoencoder")
    assert pretrained._split("double_well_control_convex") == ("double_well_control", "convex")
    info = _card("double_well", "extended_autoencoder")
    assert info["kind"] == "extended" and info["model_config"]["control_map"] == "autoencoder"
    monkeypatch.setattr(pretrained, "_card", lambda system, kind: {
        **info, "command": f"ekm-lite train double-well --checkpoint-dir {tmp_path}"})
    path = _write_checkpoint("double_well", "extended_autoencoder")
    assert path == tmp_path / "double_well_extended.ckpt"  # the model class's file name
