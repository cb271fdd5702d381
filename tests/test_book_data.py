"""The book's stored results that other checks and chapters read: their schema and their
internal consistency (a row edited by hand, or a fit left stale, fails here)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / "book" / "data"
EPS = ("1cm", "2cm", "5cm")


@pytest.fixture(scope="module")
def compute():
    return json.loads((DATA / "quadruped_compute.json").read_text())


def test_compute_curve_schema_and_span(compute):
    rows = compute["rows"]
    assert {r["model"] for r in rows} == {"extended", "reference"}
    for r in rows:
        assert r["train_flops"] > 0 and r["core_hours"] > 0 and r["command"]
        assert set(r["horizon"]) == set(EPS)
        # a tighter tolerance cannot hold a longer horizon
        assert r["horizon"]["1cm"] <= r["horizon"]["2cm"] <= r["horizon"]["5cm"]
    for model in ("extended", "reference"):
        flops = sorted({r["train_flops"] for r in rows if r["model"] == model})
        assert len(flops) >= 4 and flops[-1] / flops[0] >= 16, (model, flops)
    paper = compute["paper_estimate"]
    assert paper["train_flops"] == pytest.approx(
        paper["peak_flops"] * paper["utilization"] * paper["hours"] * 3600)
    assert paper["arithmetic"]


def test_compute_curve_flops_follow_from_the_step_counts(compute):
    # a run's FLOPs are its steps times a per-step count between the counts at rollout 1 and
    # at the longest rollout (the curriculum lies between them)
    for r in compute["rows"]:
        per_step = compute["flops_per_step"][r["model"]]
        low, high = min(per_step.values()), max(per_step.values())
        assert low * r["steps"] <= r["train_flops"] <= high * r["steps"], r


def test_compute_curve_fit_is_the_rows_least_squares_line(compute):
    for model, fits in compute["fit"].items():
        rows = [r for r in compute["rows"] if r["model"] == model]
        x = np.log2([r["train_flops"] for r in rows])
        for key in EPS:
            y = np.log2([max(r["horizon"][key], 0.5) for r in rows])
            slope = np.polyfit(x, y, 1)[0]
            assert fits[key]["points"] == len(rows)
            assert fits[key]["per_doubling"] == pytest.approx(2 ** slope, rel=1e-9)
            low, high = fits[key]["flops_for_120_range"]
            need = fits[key]["flops_for_120"]
            if need is not None:
                assert (low is None or low <= need) and (high is None or need <= high)


def test_quadruped_mpc_table_covers_every_task_and_controller():
    from ekm_lite.mpc.quadruped import TASKS

    stored = json.loads((DATA / "mpc_quadruped.json").read_text())
    cells = {(r["task"], r["controller"]) for r in stored["rows"]}
    tasks = {t for t, _ in cells}
    controllers = {c for _, c in cells}
    assert tasks == {"steps", "sinusoid"}
    assert controllers == {"extended", "convex", "koopman", "shooting", "zero", "simulator"}
    assert len(cells) == len(tasks) * len(controllers)
    for r in stored["rows"]:
        com = np.asarray(r["com"])
        assert com.shape == (r["steps"] + 1,) and r["steps"] == 120
        assert r["median_ms"] <= r["worst_ms"] + 1e-9
        # the metrics are those of the stored COM trace against the task's reference
        errors = com[1:] - TASKS[r["task"]].reference(r["start_com"], 0)[1:121]
        assert r["rms_cm"] == pytest.approx(100 * np.sqrt(np.mean(errors ** 2)), rel=1e-9)
        assert r["within_2cm"] == pytest.approx(np.mean(np.abs(errors) <= 0.02))
