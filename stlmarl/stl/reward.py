"""The windowed STL reward of a spec: its window, payment modes, team share and difference credit.

A :class:`~stlmarl.stl.Spec` is what a spec file says; this module is what it pays. Agent ``i``'s
reward at step ``t`` is ``sum_j c_j * clip(rho(phi_j, w, 0)) + b`` (:func:`score`), where ``w``
is the partial trace of the last ``window`` steps up to and including ``t`` (time index 0 = the
oldest kept step; fewer steps at the episode's start), the sum over the formulas paid
``every_step``. Signals are arrays ``[..., steps]``: leading axes are agents / envs, evaluated in
one batch.

* A formula paid ``at_end`` adds ``c_j * clip(rho(phi_j, w, 0))`` once, at the agent's last step
  of the episode, over the window that ends there (:func:`end_payment`): a property of the whole
  episode, such as "end at the goal and stay", which over a window that reaches the present step
  would only say "be at the goal now" (the suffix after now is not yet known), so that paid each
  step it would be distance shaping.
* A formula paid ``progress`` pays the same total as it accrues: at each step the change of
  ``c_j * clip(rho(phi_j, w, 0))`` since the agent's previous step (from 0 before its first;
  :func:`potential`), which sums to its value at the agent's last step. That is potential-based
  shaping (Ng et al., 1999) of the ``at_end`` payment: dense, and with no discount the same
  optimal policies. :func:`payment` adds both to a step's reward.
* With ``team_share`` = s, the reward an agent is trained on is ``(1 - s) r_i + s mean_j r_j``
  over the agents present at the step (:func:`team_mix`; mpe2's ``local_ratio`` mix, the other way
  round), for a task where agent ``i``'s formulas speak for a part of the team's job that any
  agent may do (Simple Spread II: landmark ``i``, covered by whoever). The STL return reported
  stays each agent's own ``r_i``.
* With ``credit: difference`` (Wolpert & Tumer 2002, Agogino & Tumer 2008; no ``team_share``
  then), agent ``i`` is trained on ``r_i - t_i + D_i``: its own reward with its own row's task
  payment ``t_i`` replaced by its difference reward ``D_i = sum_k t_k - sum_k t_k^{-i}``, what the
  task formulas pay over every row ``k``, less what they would pay had agent ``i`` not been in the
  scene, the other agents' trajectories unchanged (:class:`DifferenceCredit`). Two agents on one
  landmark each get little (either covers it without the other); an agent alone on a landmark
  gets all of its value. Its safety formulas and the bias stay its own. A payment ``t`` is what
  :func:`payment` pays a row at a step. Infos convention: agent ``i``'s info holds
  :data:`COUNTERFACTUAL_KEY`: ``{signal: [n] values}``, the task formulas' signals of every row
  ``k`` at this step computed without agent ``i`` (memory signals such as ``visited_first`` kept
  over the counterfactual episode).

An episode's running tally of these payments is :class:`stlmarl.metrics.EpisodeScore`.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .errors import STLError
from .semantics import Trace, prepare_trace
from .spec import Spec, SpecFormula

#: the info key of the counterfactual task signals (``credit: difference``)
COUNTERFACTUAL_KEY = "stl_counterfactual"

Robustness = Mapping[str, np.ndarray]


def window_trace(spec: Spec, signals: Mapping[str, ArrayLike] | Trace) -> Trace:
    """The last ``spec.window`` steps of ``signals`` (arrays ``[..., steps]``), validated."""
    if isinstance(signals, Trace):
        trace = signals
    else:
        trace = prepare_trace(signals, spec.signal_names, spec.nan_checked_signals)
    steps = trace.length
    if steps <= spec.window:
        return trace
    cut = {n: (a[..., -spec.window :] if a.shape[-1] == steps else a) for n, a in trace.arrays.items()}
    return Trace(cut, (*trace.shape[:-1], spec.window))


def score(spec: Spec, signals: Mapping[str, ArrayLike] | Trace) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The step reward ``sum_j c_j * clip(rho(phi_j, w, 0)) + b`` over the window and the formulas
    paid ``every_step`` (``[...]``), and the unclipped robustness of every formula (those paid
    otherwise included), from one evaluation."""
    trace = window_trace(spec, signals)
    total = np.full(trace.shape[:-1], spec.bias, dtype=np.float64)
    robustness = {}
    with np.errstate(all="ignore"):
        for f in spec.formulas:
            rho = robustness[f.name] = f.formula.evaluate_at(trace, 0)
            if f.paid == "every_step":
                total += f.weight * f.clipped(rho)
    return total, robustness


def window_reward(spec: Spec, signals: Mapping[str, ArrayLike] | Trace) -> np.ndarray:
    """:func:`score`'s reward alone: ``[...]`` (add :func:`end_payment` at an agent's last step)."""
    return score(spec, signals)[0]


def window_robustness(spec: Spec, signals: Mapping[str, ArrayLike] | Trace) -> dict[str, np.ndarray]:
    """Unclipped ``rho(phi_j, w, 0)`` of every formula over the window: name -> ``[...]``."""
    trace = window_trace(spec, signals)
    return {f.name: f.formula.robustness(trace, 0) for f in spec.formulas}


def _weighted(formulas: Sequence[SpecFormula], robustness: Robustness) -> np.ndarray | float:
    """``sum_j c_j * clip(rho_j)`` over ``formulas``."""
    total: np.ndarray | float = 0.0
    for f in formulas:
        total = total + f.weight * f.clipped(robustness[f.name])
    return total


def every_step_payment(spec: Spec, robustness: Robustness) -> np.ndarray | float:
    """:func:`score`'s reward from its robustness: ``sum_j c_j * clip(rho_j) + b`` over the
    formulas paid ``every_step`` (``robustness`` may hold other formulas too)."""
    return _weighted(spec.every_step, robustness) + spec.bias


def end_payment(spec: Spec, robustness: Robustness) -> np.ndarray | float:
    """What the formulas paid ``at_end`` add at an agent's last step: ``sum_j c_j * clip(rho_j)``
    over them, from the robustness of the window ending there (0.0 if the spec has none)."""
    return _weighted(spec.at_end, robustness)


def potential(spec: Spec, robustness: Robustness) -> np.ndarray | float:
    """``sum_j c_j * clip(rho_j)`` over the formulas paid ``progress``: an agent's reward adds its
    change since the agent's previous step (0.0 if the spec has none)."""
    return _weighted(spec.progress, robustness)


def payment(
    spec: Spec,
    reward: np.ndarray,
    robustness: Robustness,
    *,
    present: np.ndarray,
    ending: np.ndarray,
    previous_potential: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """What one step pays each row and the rows' new potential: ``reward`` (the formulas paid
    ``every_step``, :func:`score`'s), plus :func:`end_payment` where ``ending``, plus the change of
    :func:`potential` since ``previous_potential`` (each row's at its previous step) for the rows
    ``present``; the others keep theirs. ``present``, ``ending``: bool, the batch shape."""
    if spec.at_end and ending.any():
        reward = reward + np.where(ending, end_payment(spec, robustness), 0.0)
    if spec.progress:
        new_potential = np.where(present, potential(spec, robustness), previous_potential)
        return reward + new_potential - previous_potential, new_potential
    return reward, previous_potential


#: the key of the bias in :func:`payment_terms`
BIAS_TERM = "bias"


def payment_terms(spec: Spec, robustness: Robustness) -> dict[str, np.ndarray]:
    """One agent's payments over its episode, term by term: ``robustness`` holds each formula's
    window robustness at each of the agent's ``T`` steps (``[T]``, step 0 its first rewarded
    step, ``T - 1`` its last); returns formula name -> ``[T]`` what it paid each step (paid
    ``every_step``: ``c_j * clip(rho_j)``; ``at_end``: that at step ``T - 1`` only; ``progress``:
    its change since the previous step, from 0), and :data:`BIAS_TERM` -> ``[T]`` the bias. Their
    sum is what :func:`score` and :func:`payment` pay the agent each step, its own reward before
    the team mix or difference credit."""
    steps = {np.shape(rho) for rho in robustness.values()}
    if len(steps) != 1 or len(next(iter(steps))) != 1:
        raise STLError(f"payment_terms needs one [T] robustness array per formula, got shapes {sorted(steps)}")
    (length,) = steps.pop()
    terms = {BIAS_TERM: np.full(length, spec.bias, dtype=np.float64)}
    for f in spec.formulas:
        paid = f.weight * f.clipped(np.asarray(robustness[f.name], dtype=np.float64))
        if f.paid == "every_step":
            terms[f.name] = paid
        elif f.paid == "at_end":
            terms[f.name] = np.where(np.arange(length) == length - 1, paid, 0.0)
        else:  # progress: the change of its potential, from 0 before the first step
            terms[f.name] = np.diff(paid, prepend=0.0)
    return terms


def team_mix(spec: Spec, reward: np.ndarray, present: np.ndarray) -> np.ndarray:
    """The training reward ``[n]`` of one step: each present agent's own ``reward`` ``[n]`` mixed
    with the mean over the ``present`` ones (bool ``[n]``) by ``spec.team_share``."""
    if spec.team_share == 0.0 or not present.any():
        return reward
    team = reward[present].mean()
    return (1.0 - spec.team_share) * reward + spec.team_share * team


class SignalWindow:
    """The last ``spec.window`` steps of a spec's signals, pushed one step at a time.

    ``push`` takes each signal's value at the new step, shape ``batch_shape`` (e.g. one value per
    agent); :meth:`score` evaluates :func:`score` on the steps kept so far.
    """

    def __init__(self, spec: Spec, batch_shape: tuple[int, ...] = ()):
        self.spec = spec
        self.batch_shape = tuple(batch_shape)
        self._names = sorted(spec.signal_names)
        # a ring of 2 * window columns: the last ``window`` steps are always one contiguous slice
        self._buffers = {n: np.zeros((*self.batch_shape, 2 * spec.window)) for n in self._names}
        self.count = 0
        self._end = 0  # the column after the newest step

    def __len__(self) -> int:
        return min(self.count, self.spec.window)

    def reset(self) -> None:
        self.count = 0
        self._end = 0

    def push(self, step: Mapping[str, ArrayLike]) -> None:
        missing = [n for n in self._names if n not in step]
        if missing:
            raise STLError(
                f"step is missing signal(s) {', '.join(map(repr, missing))} of spec {self.spec.name!r}; "
                f"the spec reads {', '.join(self._names)}; given: {', '.join(sorted(step)) or 'none'}"
            )
        window = self.spec.window
        if self._end == 2 * window:  # full ring: move the last window - 1 steps to the front
            for buffer in self._buffers.values():
                buffer[..., : window - 1] = buffer[..., window + 1 :]
            self._end = window - 1
        column = self._end
        for name in self._names:
            try:  # assignment broadcasts the value to the batch shape
                self._buffers[name][..., column] = np.asarray(step[name], dtype=np.float64)
            except (TypeError, ValueError):
                raise STLError(
                    f"signal {name!r} has shape {list(np.shape(step[name]))}, the window holds "
                    f"{list(self.batch_shape)} traces"
                ) from None
        self._end += 1
        self.count += 1

    def signals(self) -> dict[str, np.ndarray]:
        """The kept steps, oldest first: name -> ``[*batch_shape, len(self)]`` (a copy)."""
        return {n: b.copy() for n, b in self._views().items()}

    def _views(self) -> dict[str, np.ndarray]:
        """:meth:`signals` as views into the ring (valid until the next push)."""
        if self.count == 0:
            raise STLError("the signal window is empty: push a step first")
        start = self._end - len(self)
        return {n: b[..., start : self._end] for n, b in self._buffers.items()}

    def reward(self) -> np.ndarray:
        """:func:`window_reward` of the kept steps."""
        return window_reward(self.spec, self._views())

    def score(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """:func:`score` of the kept steps: the reward and each formula's robustness."""
        return score(self.spec, self._views())

    def robustness(self) -> dict[str, np.ndarray]:
        """:func:`window_robustness` of the kept steps."""
        return window_robustness(self.spec, self._views())

    def __deepcopy__(self, memo: dict) -> SignalWindow:
        """A copy of the buffers that shares the (immutable) spec."""
        twin = SignalWindow.__new__(SignalWindow)
        twin.spec, twin.batch_shape, twin._names, twin.count = self.spec, self.batch_shape, self._names, self.count
        twin._end = self._end
        twin._buffers = {n: b.copy() for n, b in self._buffers.items()}
        return twin


def score_windows(windows: Sequence[SignalWindow]) -> list[tuple[np.ndarray, dict[str, np.ndarray]]]:
    """:meth:`SignalWindow.score` of several windows of one spec, in as few evaluations as
    possible: windows that keep the same number of steps and batch shape are stacked along a new
    leading axis and scored together (the cost of an evaluation is mostly per numpy call, not
    per number, so one evaluation of 8 windows costs little more than one of 1). Results come in
    the order of ``windows``."""
    results: list = [None] * len(windows)
    groups: dict[tuple, list[int]] = {}
    for index, window in enumerate(windows):
        if window.spec is not windows[0].spec:
            raise STLError("score_windows needs windows of one spec")
        groups.setdefault((len(window), window.batch_shape), []).append(index)
    for members in groups.values():
        if len(members) == 1:
            results[members[0]] = windows[members[0]].score()
            continue
        views = [windows[i]._views() for i in members]
        stacked = {name: np.stack([v[name] for v in views]) for name in views[0]}
        reward, robustness = score(windows[members[0]].spec, stacked)
        for k, index in enumerate(members):
            results[index] = (reward[k], {name: rho[k] for name, rho in robustness.items()})
    return results


class DifferenceCredit:
    """The difference rewards of one episode (``credit: difference``), kept beside its
    :class:`~stlmarl.metrics.EpisodeScore`: the counterfactual traces ``[n removed, n rows,
    steps]`` of the task formulas' signals, and each row's task payment."""

    def __init__(self, spec: Spec, agents: Sequence[str]):
        self.task = spec.task_spec
        self.source = spec.name
        n = len(agents)
        #: the counterfactual traces ``[n removed, n rows, steps]`` of the task formulas' signals
        self.window = SignalWindow(self.task, (n, n))
        self._names = sorted(self.task.signal_names)
        self._values = {name: np.zeros((n, n)) for name in self._names}
        self._potential = np.zeros(n)  # the rows' task potential at their latest step
        self._counterfactual_potential = np.zeros((n, n))

    def push(self, infos: Mapping[str, Mapping], index: Mapping[str, int]) -> None:
        """Record the step's counterfactual signals from the infos of the agents present."""
        values = self._values
        for agent, info in infos.items():
            signals = info.get(COUNTERFACTUAL_KEY)
            if signals is None:
                raise STLError(
                    f"spec {self.source!r} pays difference rewards (credit: difference), and agent {agent!r}'s "
                    f"info has no {COUNTERFACTUAL_KEY!r} (keys: {sorted(info)}); the env must give every agent's "
                    "task signals without it (envs.mpe.simple_spread2 does, for N >= 2)"
                )
            i = index[agent]
            for name in self._names:
                if name not in signals:
                    raise STLError(
                        f"agent {agent!r}'s {COUNTERFACTUAL_KEY} lack {name!r} (the task formulas of spec "
                        f"{self.source!r} read {', '.join(self._names)}); given: {', '.join(sorted(signals))}"
                    )
                row = np.asarray(signals[name], dtype=np.float64)
                if row.shape != values[name][i].shape:
                    raise STLError(
                        f"agent {agent!r}'s {COUNTERFACTUAL_KEY}[{name!r}] has shape {list(row.shape)}, "
                        f"expected one value per agent row: [{len(values[name][i])}]"
                    )
                values[name][i] = row
        self.window.push(values)

    def rewards(
        self,
        present: np.ndarray,
        ending: np.ndarray,
        reward: np.ndarray,
        robustness: Robustness,
        counterfactual: tuple[np.ndarray, Robustness] | None = None,
    ) -> np.ndarray:
        """``[n]`` training rewards ``r_i - t_i + D_i`` of one step. ``reward``: each agent's own
        reward ``r`` (every formula, with its ``at_end`` and ``progress`` payments), ``robustness``
        the real rows' (``[n]`` per formula), ``present`` / ``ending`` bool ``[n]``; ``counterfactual``:
        this window's score (``self.window.score()``, or batched by :func:`score_windows`)."""
        task = self.task
        own, self._potential = payment(
            task,
            every_step_payment(task, robustness),
            robustness,
            present=present,
            ending=ending,
            previous_potential=self._potential,
        )
        cf_reward, cf_robustness = self.window.score() if counterfactual is None else counterfactual
        both = present[:, None] & present[None, :]
        cf_rows, self._counterfactual_potential = payment(
            task,
            cf_reward,
            cf_robustness,
            present=both,
            ending=ending[None, :] & both,
            previous_potential=self._counterfactual_potential,
        )
        team = np.where(present, own, 0.0).sum()
        without = np.where(both, cf_rows, 0.0).sum(axis=1)  # [n]: the team's task payment without agent i
        return np.where(present, reward - own + team - without, 0.0)

    def __deepcopy__(self, memo: dict) -> DifferenceCredit:
        """A copy that shares the immutable task spec (the window copies its own buffers)."""
        twin = DifferenceCredit.__new__(DifferenceCredit)
        for key, value in self.__dict__.items():
            setattr(twin, key, value if key == "task" else copy.deepcopy(value, memo))
        return twin
