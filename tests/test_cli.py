"""The command line end to end on a tiny model: train (resumable), export, load, evaluate."""

import json

import pytest

from ekm_lite import cli, pretrained


@pytest.fixture
def package_dir(tmp_path, monkeypatch):
    """Exports go to a temporary folder instead of the package's pretrained/, and data to a
    cache of this test's own (other tests count the files in the session's cache)."""
    monkeypatch.setenv("EKM_LITE_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "pretrained"
    folder.mkdir()
    monkeypatch.setattr(pretrained, "PRETRAINED_DIR", folder)
    monkeypatch.setattr(cli, "PRETRAINED_DIR", folder)
    return folder


def test_train_export_load_evaluate(package_dir, tmp_path, capsys):
    tiny = ["train", "double-well", "--model", "extended", "--set", "n_z=6",
            "--set", "lift_width=8", "--set", "lift_depth=1", "--set", "icnn_width=8",
            "--set", "map_width=8", "--steps", "4", "--batch", "8", "--rollout", "3", "4",
            "--data-steps", "4000", "--threads", "1", "--consistency-weight", "0.5",
            "--eval-every", "2", "--quiet", "--checkpoint-dir", str(tmp_path / "ckpt")]
    cli.main(tiny + ["--export"])
    card = json.loads((package_dir / "double_well_extended.json").read_text())
    assert card["command"].startswith("ekm-lite train double-well --model extended")
    assert card["train_config"]["consistency_weight"] == 0.5
    assert [p["step"] for p in card["learning_curve"]] == [2, 4]
    assert card["stats_eps0.1"]["n"] == 1000 and "control_map" in card
    model = pretrained.load_pretrained("double_well", "extended")
    assert model.config.n_z == 6 and not model.training
    capsys.readouterr()
    cli.main(["evaluate", "double-well", "--model", "extended"])
    out = capsys.readouterr().out
    assert f"median {card['stats_eps0.1']['median']:.1f}" in out

    # a second stage starts from the first one's checkpoint, and its card tells both
    cli.main(tiny[:-2] + ["--checkpoint-dir", str(tmp_path / "ckpt2"), "--init",
                          str(tmp_path / "ckpt" / "double_well_extended.ckpt"), "--export"])
    card = json.loads((package_dir / "double_well_extended.json").read_text())
    assert card["init"]["step"] == 4 and card["init"]["command"].endswith("--export")


def test_unknown_choices_are_refused(capsys):
    with pytest.raises(SystemExit):
        cli.main(["train", "double-well", "--model", "spline"])
    assert "invalid choice" in capsys.readouterr().err


def test_mirror_is_refused_for_a_system_without_one():
    with pytest.raises(SystemExit, match="no mirror symmetry"):
        cli.main(["train", "double-well", "--model", "koopman", "--mirror", "--steps", "1"])


def test_data_chains_cut_the_data_into_that_many_runs(package_dir, capsys):
    cli.main(["data", "double-well", "--data-steps", "4000", "--data-chains", "8"])
    assert "y (8, 501, 1)" in capsys.readouterr().out  # 8 runs of 500 steps, 501 observations
    with pytest.raises(SystemExit, match="fix their own chains"):
        cli.main(["data", "double-well-control", "--data-steps", "4000", "--data-chains", "8"])
