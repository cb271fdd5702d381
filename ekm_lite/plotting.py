"""Figures of the paper, as pure functions that draw on matplotlib Axes they are given.

Nothing in the core imports this module; chapters and scripts do.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

# One colour per model, used by every chapter so a model looks the same everywhere.
_COLORS = {
    "truth": "black", "extended": "tab:green", "convex": "tab:orange", "koopman": "tab:blue",
    "edmd": "tab:purple", "carleman": "tab:red", "oracle": "tab:cyan",
}


def _color(name: str, index: int) -> str:
    for key, color in _COLORS.items():
        if key in name.lower():
            return color
    return f"C{index % 10}"


def plot_prediction(ax_y, ax_u, truth, predictions: Mapping[str, np.ndarray], u_future,
                    y_past=None, ylabel: str = "particle position", ulabel: str = "control force",
                    eps: float | None = None, min_span: float = 1.0):
    """The paper's Figure 2 layout: outputs over time for the truth and each model, force below.

    Args:
        ax_y: axes for the predicted quantity.
        ax_u: axes for the control (or None to skip it).
        truth: (n,) true outputs at steps 1..n after the history.
        predictions: name -> (n,) predicted outputs.
        u_future: (n,) or (n, n_u) controls applied at steps 0..n-1.
        y_past: optional (T+1,) observed history, drawn at steps -T..0.
        eps: optional tolerance band drawn around the truth.
        min_span: the y-range shows at least this span around the truth (1 for the double
            well's positions; about 0.2 for a COM height in meters).
    """
    truth = np.asarray(truth, dtype=float).reshape(-1)
    steps = np.arange(1, truth.size + 1)
    if y_past is not None:
        y_past = np.asarray(y_past, dtype=float).reshape(-1)
        ax_y.plot(np.arange(-y_past.size + 1, 1), y_past, color="black", lw=2, alpha=0.4,
                  label="observed history")
    ax_y.plot(steps, truth, color=_COLORS["truth"], lw=2, label="true trajectory")
    if eps is not None:
        ax_y.fill_between(steps, truth - eps, truth + eps, color="black", alpha=0.08, lw=0,
                          label=f"truth +- {eps:g}")
    for i, (name, pred) in enumerate(predictions.items()):
        pred = np.asarray(pred, dtype=float).reshape(-1)
        shown = np.where(np.abs(pred) < 1e3, pred, np.nan)  # hide blown-up predictions
        ax_y.plot(steps, shown, color=_color(name, i), lw=1.5, label=name)
    lo, hi = np.min(truth), np.max(truth)
    pad = 0.5 * max(hi - lo, min_span)
    ax_y.set_ylim(lo - pad, hi + pad)
    ax_y.set_ylabel(ylabel)
    ax_y.legend(loc="upper left", fontsize="small", ncol=2)
    if ax_u is not None:
        u = np.asarray(u_future, dtype=float)
        u = u[:, 0] if u.ndim == 2 else u
        ax_u.step(np.arange(u.size), u, where="post", color="black", lw=0.8)
        ax_u.set_ylabel(ulabel)
        ax_u.set_xlabel("time steps")
    else:
        ax_y.set_xlabel("time steps")


def plot_horizon_histogram(ax, horizons: Mapping[str, np.ndarray], bins: int = 40,
                           max_steps: int | None = None):
    """Distribution of per-window valid horizons, one step histogram per predictor."""
    top = max_steps or max(int(np.max(h)) for h in horizons.values())
    edges = np.linspace(0, top, bins + 1)
    for i, (name, h) in enumerate(horizons.items()):
        ax.hist(h, bins=edges, histtype="step", lw=1.5, color=_color(name, i),
                label=f"{name} (median {np.median(h):.0f})")
    ax.set_xlabel("valid prediction horizon (steps)")
    ax.set_ylabel("windows")
    ax.legend(fontsize="small")


def animate_double_well(runs: Mapping[str, np.ndarray], target: float, dt: float = 0.1,
                        every: int = 2, interval: int = 80, dpi: int = 100,
                        title: str | None = None):
    """An animation of closed loops: each particle on the potential U(x) = (1 - x^2)^2.

    Args:
        runs: name -> (N + 1,) positions of one closed loop (all the same length).
        target: the task's target, drawn as a dashed line.
        dt: timestep, for the clock.
        every: draw every ``every``-th step.
        interval: milliseconds between frames.
        dpi: resolution of the frames (the embedded HTML grows with its square).
        title: optional axes title.

    Returns:
        A ``matplotlib.animation.FuncAnimation`` (show it with ``HTML(anim.to_jshtml())``);
        its figure is closed, so it is not drawn a second time.
    """
    import matplotlib.pyplot as plt
    from matplotlib import animation

    x = np.linspace(-1.7, 1.7, 200)
    fig, ax = plt.subplots(figsize=(5.5, 2.8), dpi=dpi)
    ax.plot(x, (1 - x**2) ** 2, color="0.6")
    if title:
        ax.set_title(title, fontsize=9)
    ax.axvline(target, ls="--", color="0.4", lw=1)
    ax.set(xlim=(-1.7, 1.7), ylim=(-0.2, 2.2), xlabel="x", ylabel="U(x)")
    dots = {name: ax.plot([], [], "o", ms=10, color=_color(name, i), label=name)[0]
            for i, name in enumerate(runs)}
    ax.legend(loc="upper center", fontsize=8, ncol=len(runs))
    clock = ax.text(0.02, 0.9, "", transform=ax.transAxes)
    n = len(next(iter(runs.values())))

    def draw(frame):
        k = min(frame * every, n - 1)
        for name, positions in runs.items():
            dots[name].set_data([positions[k]], [(1 - positions[k] ** 2) ** 2])
        clock.set_text(f"t = {k * dt:.1f} s")
        return (*dots.values(), clock)

    anim = animation.FuncAnimation(fig, draw, frames=(n - 1) // every + 1, interval=interval)
    plt.close(fig)
    return anim


def plot_error_by_step(ax, diagnoses: Mapping, eps: float | None = None,
                       trained_length: int | None = None):
    """Median absolute error at every predicted step, with the quartiles as a band.

    Args:
        ax: the Axes to draw on.
        diagnoses: name -> :class:`ekm_lite.diagnose.Diagnosis`.
        eps: draw the tolerance as a horizontal line.
        trained_length: draw the longest training rollout as a vertical line.
    """
    for i, (name, d) in enumerate(diagnoses.items()):
        steps = np.arange(1, len(d.error_median) + 1)
        color = _color(name, i)
        ax.semilogy(steps, d.error_median, color=color, label=name)
        ax.fill_between(steps, d.error_q25, d.error_q75, color=color, alpha=0.15, lw=0)
    if eps is not None:
        ax.axhline(eps, color="grey", lw=0.8, ls="--")
    if trained_length is not None:
        ax.axvline(trained_length, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("predicted step")
    ax.set_ylabel("|error| (median, quartiles)")
    ax.legend(fontsize="small")
    return ax


# matplotlib's JavaScript player draws its buttons with Font Awesome icons, linked from a CDN;
# small inline SVG icons draw the same buttons with nothing to fetch and no font to miss (the
# media characters U+23EE, U+23ED and U+23F8 are in none of Debian's default fonts).
_ICON_PATHS = {
    "fa fa-minus": "M1 5h10v2H1z",
    "fa fa-fast-backward": "M0 1h2v10H0zM7 1v10L2 6zM12 1v10L7 6z",
    "fa fa-step-backward": "M1 1h2v10H1zM11 1v10L4 6z",
    "fa fa-play fa-flip-horizontal": "M10 1v10L2 6z",
    "fa fa-pause": "M2 1h3v10H2zM7 1h3v10H7z",
    "fa fa-play": "M2 1l8 5-8 5z",
    "fa fa-step-forward": "M9 1h2v10H9zM1 1l7 5-7 5z",
    "fa fa-fast-forward": "M10 1h2v10h-2zM0 1l5 5-5 5zM5 1l5 5-5 5z",
    "fa fa-plus": "M5 1h2v4h4v2H7v4H5V7H1V5h4z",
}
_PLAYER_ICONS = {
    icon: ('<svg class="anim-icon" width="12" height="12" viewBox="0 0 12 12" '
           'aria-hidden="true" focusable="false" style="vertical-align: middle">'
           f'<path d="{path}" fill="currentColor"/></svg>')
    for icon, path in _ICON_PATHS.items()
}


def animation_html(anim, frame_format: str = "jpeg") -> str:
    """An animation as self-contained HTML that requests nothing from the network.

    matplotlib's ``to_jshtml`` player, with its Font Awesome stylesheet link (a CDN request)
    removed and its button icons drawn as inline SVG; frames are embedded as JPEG by
    default, several times smaller than PNG.

    Args:
        anim: a ``matplotlib.animation.Animation``.
        frame_format: "jpeg" or "png".

    Example:
        >>> html = animation_html(animate_double_well({"a": np.zeros(5)}, target=1.0))
        >>> "font-awesome" in html, "<img" in html
        (False, True)
    """
    import re

    import matplotlib as mpl

    if frame_format not in ("jpeg", "png"):
        raise ValueError(f"frame_format must be 'jpeg' or 'png', got {frame_format!r}")
    with mpl.rc_context({"animation.frame_format": frame_format}):
        html = anim.to_jshtml()
    html = re.sub(r'<link rel="stylesheet"\s+href="[^"]*font-awesome[^"]*">', "", html)
    for icon, text in _PLAYER_ICONS.items():
        html = html.replace(f'<i class="{icon}"></i>', text)
    if "font-awesome" in html or '<i class="fa' in html:
        raise RuntimeError("matplotlib's player changed: an icon or stylesheet was not replaced")
    return html
