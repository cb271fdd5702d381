"""Draw docs/figure.png, the README's figure: python scripts/make_readme_figure.py

One held-out double-well window in the paper's Figure 2 layout: the truth, the baselines, the
shipped neural models, and the physical ceiling.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import ekm_lite as ek  # noqa: E402
from ekm_lite.baselines import (  # noqa: E402
    CarlemanDoubleWell,
    EDMDc,
    Identity,
    OracleDoubleWell,
    Polynomial,
    TimeDelay,
)
from ekm_lite.evaluate import heldout_windows  # noqa: E402
from ekm_lite.plotting import plot_prediction  # noqa: E402
from ekm_lite.pretrained import load_pretrained  # noqa: E402

FIGURE = Path(__file__).resolve().parents[1] / "docs" / "figure.png"


def main(path: Path = FIGURE) -> None:
    window = heldout_windows().subset(slice(3, 4))
    edmd = EDMDc(Identity() + Polynomial(3, bias=True), TimeDelay(2)).fit(ek.DoubleWell().dataset())
    predictors = {
        "EDMDc, cubic of 2 delays": edmd,
        "Carleman, order 5": CarlemanDoubleWell(5),
        "oracle, velocity off by 0.01": OracleDoubleWell(1e-2),
    }
    shipped = {"extended": "Extended Koopman", "convex": "Convex Koopman",
               "koopman": "traditional Koopman"}
    for kind, name in shipped.items():  # the three model classes (not the MPC models)
        predictors[name] = load_pretrained("double_well", kind)
    steps = 120
    predictions = {n: window.predict(p)[0, :steps, 0] for n, p in predictors.items()}
    fig, (ax_y, ax_u) = plt.subplots(2, 1, figsize=(9, 4.2), sharex=True,
                                     gridspec_kw={"height_ratios": [3, 1]})
    plot_prediction(ax_y, ax_u, window.head[0, :steps, 0], predictions,
                    window.u_future[0, :steps], y_past=window.y_hist[0, -3:, 0], eps=0.1)
    ax_y.set_title("Predicting a particle in a double well (held-out window)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)


if __name__ == "__main__":
    main()
