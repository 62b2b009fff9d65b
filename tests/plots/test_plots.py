"""The figures: PNGs with one panel per formula / curve, headless."""

from __future__ import annotations

import matplotlib.image
import matplotlib.pyplot as plt
import numpy as np
import pytest

from stlmarl.plots import CURVES, curve_points, env_steps_axis, learning_curves, robustness_figure, steps_label


def test_robustness_figure_is_a_png_with_the_zero_line(tmp_path):
    history = [{"safe": np.array([1.0 - t, 2.0]), "reach": np.array([np.inf, np.nan])} for t in range(5)]
    path = robustness_figure(history, ["a", "b"], tmp_path / "r.png", "episode")
    image = matplotlib.image.imread(path)
    assert image.ndim == 3
    assert image.shape[0] > 200  # two panels stacked
    with pytest.raises(ValueError, match="no steps"):
        robustness_figure([], ["a"], tmp_path / "empty.png")


def test_learning_curves_skip_iterations_without_the_metric(tmp_path):
    history = [(1024 * k, {"train/stl_return": -100.0 + k} if k % 2 else {}) for k in range(1, 8)]
    history.append((8000, {"train/stl_return": float("nan")}))  # an iteration in which no episode ended
    history.append((9000, dict.fromkeys(CURVES, 1.0)))
    assert curve_points(history, "train/stl_return") == [
        (1024, -99.0),
        (3072, -97.0),
        (5120, -95.0),
        (7168, -93.0),
        (9000, 1.0),
    ]
    assert curve_points(history, "train/safety_rate") == [(9000, 1.0)]
    path = learning_curves(history, tmp_path / "c.png")
    assert matplotlib.image.imread(path).shape[2] in (3, 4)  # the panels drawn from those points


def test_env_steps_ticks_are_short():
    assert [steps_label(x) for x in (0, 500, 25_600, 300_000, 1_500_000, -2_000)] == [
        "0",
        "500",
        "25.6k",
        "300k",
        "1.5M",
        "-2k",
    ]
    fig, ax = plt.subplots()
    ax.plot([0, 300_000], [0, 1])
    env_steps_axis(ax)
    fig.canvas.draw()
    labels = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
    plt.close(fig)
    assert "300k" in labels, labels
    assert len(labels) <= 6, labels
    assert ax.get_xlabel() == "env steps"
