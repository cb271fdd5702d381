"""ekm_lite: a small PyTorch library that rebuilds *Extended Koopman Models* (Spanbauer & Hunter).

The public surface is what the package ``__all__`` lists name (``book/api.md`` documents each)::

    systems:    DoubleWell, Quadruped; their trajectories as a TrajectorySet.
    models:     make_model and the three model configs (ekm_lite.models).
    nets:       ResidualMLP, ICNN, ControlMap, CubicBoundedMap (ekm_lite.nets).
    training:   TrainConfig, train, load_checkpoint.
    shipped:    load_pretrained (each model carries its card: ``model.card``).
    evaluation: heldout_windows, horizons, horizon_table, valid_horizon, diagnose.
    baselines:  Carleman, EDMDc and its dictionaries, the oracles, hold-last (ekm_lite.baselines).
    control:    make_controller, run_closed_loop, TASKS (ekm_lite.mpc; the quadruped's in
                ekm_lite.mpc.quadruped).
    envs:       DoubleWellEnv, QuadrupedEnv for gymnasium (ekm_lite.envs, imported on its own).
    exercises:  check, the chapters' self-checks (ekm_lite.exercises).
    figures:    plot_prediction, plot_horizon_histogram, plot_error_by_step,
                animate_double_well, animation_html, prediction_explorer, markdown_table.

Everything else is private (a leading underscore, or not in its module's ``__all__``); the
types these functions return (a model class, a closed-loop record) are documented beside
them.
"""

from ekm_lite.checkpoint import load_checkpoint
from ekm_lite.data import TrajectorySet
from ekm_lite.diagnose import diagnose
from ekm_lite.evaluate import heldout_windows, horizon_table, horizons
from ekm_lite.metrics import valid_horizon
from ekm_lite.models import make_model
from ekm_lite.pretrained import load_pretrained
from ekm_lite.systems import DoubleWell, Quadruped
from ekm_lite.tables import markdown_table
from ekm_lite.train import TrainConfig, train

#: Figures need matplotlib (and the explorer ipywidgets): imported on first use, so that the
#: core needs neither (``pip install 'ekm_lite[plot]'``).
_FIGURES = {"animate_double_well": "plotting", "animation_html": "plotting",
            "plot_error_by_step": "plotting", "plot_horizon_histogram": "plotting",
            "plot_prediction": "plotting", "prediction_explorer": "widgets"}


def __getattr__(name: str):
    if name in _FIGURES:
        import importlib

        return getattr(importlib.import_module(f"ekm_lite.{_FIGURES[name]}"), name)
    raise AttributeError(f"module 'ekm_lite' has no attribute {name!r}")


#: The version of the package.
__version__ = "0.1.0"

__all__ = ["DoubleWell", "Quadruped", "TrainConfig", "TrajectorySet", "animate_double_well",
           "animation_html", "diagnose", "heldout_windows", "horizon_table", "horizons",
           "load_checkpoint", "load_pretrained", "make_model", "markdown_table",
           "plot_error_by_step", "plot_horizon_histogram", "plot_prediction",
           "prediction_explorer", "train", "valid_horizon"]
