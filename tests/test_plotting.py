import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ekm_lite.baselines import OracleDoubleWell  # noqa: E402
from ekm_lite.evaluate import heldout_windows  # noqa: E402
from ekm_lite.plotting import plot_horizon_histogram, plot_prediction  # noqa: E402


def test_figure_two_layout_draws_every_prediction():
    fig, (ax_y, ax_u) = plt.subplots(2, 1)
    truth = np.sin(np.arange(30) / 5)
    plot_prediction(ax_y, ax_u, truth, {"koopman": truth + 0.1, "blown up": truth * 1e6},
                    np.ones((30, 1)), y_past=[0.0, 0.1, 0.2], eps=0.1)
    labels = [line.get_label() for line in ax_y.get_lines()]
    assert labels == ["observed history", "true trajectory", "koopman", "blown up"]
    assert np.isnan(ax_y.get_lines()[-1].get_ydata()[1:]).all()  # huge values are hidden
    assert len(ax_u.get_lines()) == 1
    plt.close(fig)


def test_histogram_and_explorer():
    fig, ax = plt.subplots()
    plot_horizon_histogram(ax, {"a": np.array([1, 2, 3]), "b": np.array([5, 6, 7])})
    assert "median 2" in ax.get_legend().get_texts()[0].get_text()
    plt.close(fig)

    from ekm_lite.widgets import prediction_explorer

    windows = heldout_windows(n_windows=20, horizon=30, max_history=2)
    box = prediction_explorer({"oracle": OracleDoubleWell(1e-2)}, windows, steps=30)
    slider, image = box.children[0].children[0], box.children[1]
    first = image.value
    assert first[:8] == b"\x89PNG\r\n\x1a\n"  # the figure, as a PNG
    slider.value = 5  # redraws
    assert slider.max == 19 and image.value != first
    assert plt.get_fignums() == []  # no pyplot figure left open


def test_animation_buttons_are_inline_svg_icons():
    import html as html_lib
    import re

    from ekm_lite.plotting import animate_double_well, animation_html

    page = animation_html(animate_double_well({"a": np.zeros(4)}, target=1.0, dpi=20))
    assert "font-awesome" not in page and not re.search(r'class="[^"]*\bfa\b', page)
    buttons = re.findall(r'<button\b([^>]*)>(.*?)</button>', page, flags=re.S)
    titles = [re.search(r'title="([^"]*)"', attrs).group(1) for attrs, _ in buttons]
    assert titles == ["Decrease speed", "First frame", "Previous frame", "Play backwards",
                      "Pause", "Play", "Next frame", "Last frame", "Increase speed"]
    icons = set()
    for title, (_, label) in zip(titles, buttons, strict=True):
        # what the button draws: no character a font could lack (Latin-1 only), one SVG icon
        text = html_lib.unescape(label)
        assert all(ord(c) < 256 for c in text), f"{title}: {text!r}"
        svg = re.fullmatch(r'\s*<svg [^>]*width="12" height="12" viewBox="0 0 12 12"[^>]*>'
                           r'<path d="([^"]+)" fill="currentColor"/></svg>\s*', label)
        assert svg, f"{title}: {label!r}"
        icons.add(svg.group(1))
    assert len(icons) == 9  # nine different icons
