"""Figures for MLflow: robustness of an evaluated episode, learning curves of a training run.

Headless: matplotlib's Agg backend, PNG files. Neither function imports RLlib.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import FuncFormatter, MaxNLocator

#: the training metrics :func:`learning_curves` draws for every scenario, with their panel titles
CURVES = {
    "train/stl_return": "STL return (episode, all agents)",
    "train/safety_rate": "safety rate (episodes without collision)",
    "train/shield/interventions": "shield interventions (agent-steps / episode)",
}


def robustness_figure(
    history: Sequence[Mapping[str, np.ndarray]], agents: Sequence[str], path: str | Path, title: str = ""
) -> Path:
    """One panel per formula, one line per agent: the formula's robustness over the reward
    window at each env step (``history[t][formula]`` ``[n]``, NaN where the agent was gone), the
    0 line marked (above: satisfied). Written to ``path`` (PNG)."""
    if not history:
        raise ValueError("no steps to plot")
    names = list(history[0])
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.2 * len(names)), sharex=True, squeeze=False)
    steps = np.arange(1, len(history) + 1)
    for ax, name in zip(axes[:, 0], names, strict=True):
        values = np.array([h[name] for h in history], dtype=np.float64)  # [T, n]
        for i, agent in enumerate(agents):
            ax.plot(steps, values[:, i], label=agent, linewidth=1.2)
        ax.axhline(0.0, color="black", linewidth=0.8, linestyle="--")
        ax.set_ylabel("robustness")
        ax.set_title(name, fontsize=10)
        finite = values[np.isfinite(values)]
        if finite.size:  # +-inf (nothing near) would flatten the panel: show the finite range
            low, high = float(finite.min()), float(finite.max())
            pad = max(0.05 * (high - low), 0.5)
            ax.set_ylim(min(low, 0.0) - pad, max(high, 0.0) + pad)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=len(agents))
    axes[-1, 0].set_xlabel("env step")
    return _save(fig, path, title)


def learning_curves(
    history: Sequence[tuple[int, Mapping[str, float]]],
    path: str | Path,
    title: str = "",
    headline: tuple[str, str] | None = None,
) -> Path:
    """The :data:`CURVES` metrics against env steps, one panel each, from ``history``: one
    ``(env steps, metrics)`` pair per training iteration (iterations without the metric, e.g. no
    episode ended, are skipped), with the scenario's headline metric ``(key, title)`` second
    (``envs.scenarios.Scenario.metrics``: Traffic-jam's arrival rate, MPE's covered share).
    Written to ``path`` (PNG)."""
    curves = list(CURVES.items())
    if headline is not None:
        curves.insert(1, headline)
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), squeeze=False)
    for ax, (key, label) in zip(axes.ravel(), curves, strict=False):
        points = curve_points(history, key)
        if points:
            x, y = zip(*points, strict=True)
            ax.plot(x, y, linewidth=1.2)
        ax.set_title(label, fontsize=10)
        env_steps_axis(ax)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(curves) :]:
        ax.set_visible(False)
    return _save(fig, path, title)


def curve_points(history: Sequence[tuple[int, Mapping[str, float]]], key: str) -> list[tuple[int, float]]:
    """``(env steps, value)`` of metric ``key`` over ``history``, the iterations that lack it or
    logged a non-finite value (no episode ended: NaN) left out."""
    return [(steps, m[key]) for steps, m in history if key in m and np.isfinite(m[key])]


def steps_label(steps: float) -> str:
    """A step count as a short tick label: 0, 500, 25k, 300k, 1.5M."""
    if abs(steps) >= 1e6:
        return f"{steps / 1e6:g}M"
    if abs(steps) >= 1e3:
        return f"{steps / 1e3:g}k"
    return f"{steps:g}"


def env_steps_axis(ax: plt.Axes) -> None:
    """Label ``ax``'s x axis as env steps, with at most 6 short ticks (``300000`` written in full
    overlaps its neighbours in a panel 4 inches wide)."""
    ax.set_xlabel("env steps")
    ax.xaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: steps_label(x)))


def _save(fig: plt.Figure, path: str | Path, title: str) -> Path:
    """Title (if any), layout, write ``path`` as PNG, free the figure."""
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
