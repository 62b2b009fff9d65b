"""Figures for MLflow: robustness of an evaluated episode, and metrics against env steps.

:func:`curve_panels` is the one drawing of curves against env steps: a training's learning
curves (:func:`learning_curves`), the report's means over seeds with their bootstrap bands
(``jobs.report``) and ``jobs.stock_spread``'s comparison all go through it. Headless:
matplotlib's Agg backend, PNG files. Nothing here imports RLlib.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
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


@dataclass
class Curve:
    """One line of a panel: ``x`` (env steps) and ``y`` ``[points]``; ``band`` ``(low, high)``,
    each ``[points]``, is shaded around it (a confidence band over seeds)."""

    x: Sequence[float]
    y: Sequence[float]
    label: str = ""
    color: str | None = None
    band: tuple[Sequence[float], Sequence[float]] | None = None


def curve_panels(
    panels: Sequence[tuple[str, Sequence[Curve]]],
    path: str | Path,
    title: str = "",
    *,
    columns: int = 2,
    hlines: Sequence[tuple[float, str]] = (),
) -> Path:
    """The one way the platform draws metrics against env steps: one panel per ``(title,
    curves)`` of ``panels``, ``columns`` per row, each curve a line (its band shaded), a legend
    where curves are labelled, ``hlines`` ``(value, label)`` dashed in every panel (a reference
    such as a random policy's return). Written to ``path`` (PNG)."""
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.6 * columns + 0.8, 3.2 * rows), squeeze=False)
    for ax, (name, curves) in zip(axes.ravel(), panels, strict=False):
        for curve in curves:
            (line,) = ax.plot(curve.x, curve.y, color=curve.color, label=curve.label, linewidth=1.2)
            if curve.band is not None:
                ax.fill_between(curve.x, curve.band[0], curve.band[1], color=line.get_color(), alpha=0.2)
        for value, label in hlines:
            ax.axhline(value, color="grey", linestyle="--", label=label)
        ax.set_title(name, fontsize=10)
        env_steps_axis(ax)
        ax.grid(alpha=0.3)
        if any(c.label for c in curves) or hlines:
            ax.legend(fontsize=8)
    for ax in axes.ravel()[len(panels) :]:
        ax.set_visible(False)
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
    metrics = list(CURVES.items())
    if headline is not None:
        metrics.insert(1, headline)
    panels = []
    for key, label in metrics:
        points = curve_points(history, key)
        panels.append((label, [Curve(*zip(*points, strict=True))] if points else []))
    return curve_panels(panels, path, title)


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
