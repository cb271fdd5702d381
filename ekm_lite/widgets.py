"""ipywidgets explorers for the chapters: pick a held-out window and see every prediction.

Nothing in the core imports this module. In a live kernel the figure follows the controls; in
the static book the controls render with their saved state and the figure shows the first window.
The figure is a PNG in an ``ipywidgets.Image``, not plots captured in an ``Output`` widget (a
captured ``Output`` can hang a headless notebook executor).
"""

from __future__ import annotations

import io
from collections.abc import Mapping

from ekm_lite.data import Windows
from ekm_lite.metrics import valid_horizon


def prediction_explorer(predictors: Mapping[str, object], windows: Windows, eps: float = 0.1,
                        steps: int = 120):
    """A window slider and model checkboxes over the paper's Figure 2 layout.

    Args:
        predictors: name -> predictor with ``history`` and ``predict``.
        windows: held-out windows (cut with a history at least every predictor's).
        eps: tolerance band drawn around the truth and used for the horizons in the legend.
        steps: how many predicted steps to draw.

    Returns:
        The ``ipywidgets`` container; display it (it is the last value of a cell). Its last
        child is the figure, an ``ipywidgets.Image`` (PNG) redrawn when a control changes.
    """
    try:
        import ipywidgets as widgets
        from matplotlib.figure import Figure
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("the explorer needs ipywidgets and matplotlib: "
                          "pip install 'ekm_lite[plot]'") from err
    from ekm_lite.plotting import plot_prediction

    predictions = {name: windows.predict(p)[:, :steps, 0]
                   for name, p in predictors.items()}
    truth = windows.head[:, :steps, 0]
    horizons = {name: valid_horizon(p, truth, eps) for name, p in predictions.items()}

    index = widgets.IntSlider(value=0, min=0, max=len(windows) - 1, description="window")
    shown = widgets.SelectMultiple(options=list(predictors), value=tuple(predictors),
                                   description="models")
    image = widgets.Image(format="png")

    def draw(*_):
        k = index.value
        fig = Figure(figsize=(9, 4.5))  # not pyplot: nothing is displayed or kept open
        ax_y, ax_u = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
        chosen = {f"{n} (horizon {horizons[n][k]})": predictions[n][k] for n in shown.value}
        plot_prediction(ax_y, ax_u, truth[k], chosen, windows.u_future[k, :steps],
                        y_past=windows.y_hist[k, :, 0], eps=eps)
        ax_y.set_title(f"held-out window {k}")
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=80, bbox_inches="tight")
        image.value = buffer.getvalue()

    index.observe(draw, "value")
    shown.observe(draw, "value")
    draw()
    return widgets.VBox([widgets.HBox([index, shown]), image])
