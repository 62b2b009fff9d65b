"""Scenario STL specifications (YAML) and the windowed STL reward.

A spec file::

    name: traffic_jam
    window: 25            # L: the reward looks at the last L steps (fewer at episode start)
    bias: 0.0             # b
    clip: 50.0            # optional: each robustness is clipped to [-clip, clip] in the reward
    team_share: 0.0       # optional, in [0, 1]: the share of the team's mean in each agent's reward
    credit: own           # optional: own (default) or difference (stlmarl.credit: difference rewards)
    constants: {eps_1: 2.0, H: 24}
    shield: {gamma: 0.5, cut_in_margin: 5.0}  # optional: the shield's CBF decay rate, lane-change margin
    signals:              # every signal the formulas may read, with its meaning and unit
      gap_front: bumper-to-bumper distance to the vehicle ahead [m], +inf if none
    formulas:
      - name: safe_distance
        role: safety      # or: task
        weight: 1.0       # c_j
        formula: always[0, H] (gap_front >= eps_1)
      - name: reach_goal
        role: task
        weight: 25.0
        paid: progress    # optional: every_step (default), at_end or progress
        formula: eventually[0, H] always[0, H] (dist_goal <= eps_2)

Agent ``i``'s reward at step ``t`` is ``sum_j c_j * clip(rho(phi_j, w, 0)) + b`` where ``w`` is
the partial trace of the last ``window`` steps (time index 0 = the oldest kept step), the sum over
the formulas paid ``every_step``. A formula paid ``at_end`` adds ``c_j * clip(rho(phi_j, w, 0))``
once, at the agent's last step of the episode, over the window that ends there
(:meth:`Spec.end_reward`): a property of the whole episode, such as "end at the goal and stay",
which over a window that reaches the present step would only say "be at the goal now" (the
suffix after now is not yet known), so that paid each step it would be distance shaping. A
formula paid ``progress`` pays the same total as it accrues: at each step the change of
``c_j * clip(rho(phi_j, w, 0))`` since the agent's previous step (from 0 before its first;
:meth:`Spec.potential`), which sums to its value at the agent's last step. That is potential-based
shaping (Ng et al., 1999) of the ``at_end`` payment: dense, and with no discount the same optimal
policies. Signals are arrays ``[..., steps]``: leading axes are agents / envs, evaluated in one batch.

With ``team_share`` = s, the reward an agent is trained on is ``(1 - s) r_i + s mean_j r_j``
over the agents present at the step (mpe2's ``local_ratio`` mix, the other way round), for a
task where agent ``i``'s formulas speak for a part of the team's job that any agent may do
(Simple Spread II: landmark ``i``, covered by whoever). The STL return reported stays each
agent's own ``r_i``; its mean over the agents is the same either way.

With ``credit: difference`` (no ``team_share`` then), agent ``i`` is trained on its own reward
with its own row's task payment ``t_i`` replaced by its difference reward ``sum_k t_k - sum_k
t_k^{-i}``: what the task formulas pay over every row ``k``, less what they would pay had agent
``i`` not been there (:mod:`stlmarl.credit`; the env supplies those counterfactual signals). Its
safety formulas and the bias stay its own.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from numpy.typing import ArrayLike

from .errors import STLError, STLSyntaxError
from .formula import Formula, parse
from .parser import check_constants
from .semantics import Trace, prepare_trace

ROLES = ("task", "safety")
_SPEC_KEYS = {
    "name",
    "description",
    "window",
    "bias",
    "clip",
    "team_share",
    "credit",
    "constants",
    "signals",
    "formulas",
    "shield",
}
_SHIELD_KEYS = {"gamma", "cut_in_margin"}
_FORMULA_KEYS = {"name", "formula", "weight", "role", "clip", "paid", "description"}
#: when a formula's robustness is paid: at every step over the window; once, at the agent's last step;
#: or that last value as it accrues, step by step
PAID = ("every_step", "at_end", "progress")
#: how an agent is credited for the task formulas: its own rows' payment, or its difference reward
CREDITS = ("own", "difference")
_REQUIRED_FORMULA_KEYS = ("name", "formula", "weight", "role")


@dataclass(frozen=True)
class SpecFormula:
    """One weighted formula of a spec."""

    name: str
    formula: Formula
    weight: float
    role: str
    clip: float = math.inf
    description: str = ""
    paid: str = "every_step"  # one of PAID

    def clipped(self, rho: np.ndarray) -> np.ndarray:
        """``rho`` clipped to ``[-clip, clip]``."""
        return rho if self.clip == math.inf else np.minimum(np.maximum(rho, -self.clip), self.clip)


@dataclass(frozen=True)
class Spec:
    """A scenario's STL specification: formulas with weights and roles, window, bias."""

    name: str
    window: int
    formulas: tuple[SpecFormula, ...]
    bias: float = 0.0
    constants: Mapping[str, float] = field(default_factory=dict)
    signals: Mapping[str, str] = field(default_factory=dict)
    description: str = ""
    source: str = "<mapping>"
    #: shield settings: ``gamma`` in (0, 1], the CBF decay rate (see :mod:`stlmarl.shield`)
    shield: Mapping[str, float] = field(default_factory=dict)
    #: in [0, 1]: the team's mean reward's share in each agent's training reward (:meth:`share`)
    team_share: float = 0.0
    #: one of CREDITS: ``difference`` trains each agent on its difference reward (:mod:`stlmarl.credit`)
    credit: str = "own"

    @property
    def task(self) -> tuple[SpecFormula, ...]:
        return tuple(f for f in self.formulas if f.role == "task")

    @property
    def safety(self) -> tuple[SpecFormula, ...]:
        """The safety formulas (``role: safety``): what the shield enforces."""
        return tuple(f for f in self.formulas if f.role == "safety")

    @functools.cached_property
    def task_spec(self) -> Spec:
        """This spec's task formulas alone, without bias or sharing (what difference rewards
        evaluate on counterfactual signals)."""
        return dataclasses.replace(
            self, name=f"{self.name} (task)", formulas=self.task, bias=0.0, team_share=0.0, credit="own"
        )

    @functools.cached_property
    def every_step(self) -> tuple[SpecFormula, ...]:
        """The formulas paid at every step (``paid: every_step``, the default)."""
        return tuple(f for f in self.formulas if f.paid == "every_step")

    @functools.cached_property
    def at_end(self) -> tuple[SpecFormula, ...]:
        """The formulas paid once, at an agent's last step (``paid: at_end``; :meth:`end_reward`)."""
        return tuple(f for f in self.formulas if f.paid == "at_end")

    @functools.cached_property
    def progress(self) -> tuple[SpecFormula, ...]:
        """The formulas paid as they progress (``paid: progress``; :meth:`potential`)."""
        return tuple(f for f in self.formulas if f.paid == "progress")

    @functools.cached_property
    def signal_names(self) -> frozenset[str]:
        """The signals the formulas read."""
        return frozenset().union(*(f.formula.signals for f in self.formulas))

    @functools.cached_property
    def _nan_check(self) -> frozenset[str]:
        """The signals any formula needs scanned for NaN on input."""
        return frozenset().union(*(f.formula.nan_check for f in self.formulas))

    def share(self, reward: np.ndarray, present: np.ndarray) -> np.ndarray:
        """The training reward ``[n]`` of one step: each present agent's own ``reward`` ``[n]``
        mixed with the mean over the ``present`` ones (bool ``[n]``) by ``team_share``."""
        if self.team_share == 0.0 or not present.any():
            return reward
        team = reward[present].mean()
        return (1.0 - self.team_share) * reward + self.team_share * team

    def __getitem__(self, name: str) -> SpecFormula:
        for f in self.formulas:
            if f.name == name:
                return f
        raise KeyError(f"spec {self.name!r} has no formula {name!r}; formulas: {[f.name for f in self.formulas]}")

    def trace(self, signals: Mapping[str, ArrayLike] | Trace) -> Trace:
        """The last ``window`` steps of ``signals`` (arrays ``[..., steps]``), validated."""
        trace = signals if isinstance(signals, Trace) else prepare_trace(signals, self.signal_names, self._nan_check)
        steps = trace.length
        if steps <= self.window:
            return trace
        cut = {n: (a[..., -self.window :] if a.shape[-1] == steps else a) for n, a in trace.arrays.items()}
        return Trace(cut, (*trace.shape[:-1], self.window))

    def robustness(self, signals: Mapping[str, ArrayLike] | Trace) -> dict[str, np.ndarray]:
        """Unclipped ``rho(phi_j, w, 0)`` of every formula over the window: name -> ``[...]``."""
        trace = self.trace(signals)
        return {f.name: f.formula.robustness(trace, 0) for f in self.formulas}

    def reward(self, signals: Mapping[str, ArrayLike] | Trace) -> np.ndarray:
        """``sum_j c_j * clip(rho(phi_j, w, 0)) + b`` over the last-``window`` steps and the
        formulas paid ``every_step``: ``[...]`` (add :meth:`end_reward` at an agent's last step)."""
        return self.score(signals)[0]

    def score(self, signals: Mapping[str, ArrayLike] | Trace) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The step reward (:meth:`reward`) and the unclipped robustness of every formula (those
        paid ``at_end`` included), from one evaluation."""
        trace = self.trace(signals)
        total = np.full(trace.shape[:-1], self.bias, dtype=np.float64)
        robustness = {}
        with np.errstate(all="ignore"):
            for f in self.formulas:
                rho = robustness[f.name] = f.formula.evaluate_at(trace, 0)
                if f.paid == "every_step":
                    total += f.weight * f.clipped(rho)
        return total, robustness

    def step_reward(self, robustness: Mapping[str, np.ndarray]) -> np.ndarray | float:
        """:meth:`reward` from :meth:`score`'s robustness: ``sum_j c_j * clip(rho_j) + b`` over the
        formulas paid ``every_step`` (``robustness`` may hold other formulas too)."""
        return _weighted(self.every_step, robustness) + self.bias

    def end_reward(self, robustness: Mapping[str, np.ndarray]) -> np.ndarray | float:
        """What the formulas paid ``at_end`` add at an agent's last step: ``sum_j c_j *
        clip(rho_j)`` over them, from :meth:`score`'s robustness of the window ending there
        (0.0 if the spec has none)."""
        return _weighted(self.at_end, robustness)

    def potential(self, robustness: Mapping[str, np.ndarray]) -> np.ndarray | float:
        """``sum_j c_j * clip(rho_j)`` over the formulas paid ``progress``, from :meth:`score`'s
        robustness: an agent's reward adds its change since the agent's previous step (0.0 if
        the spec has none)."""
        return _weighted(self.progress, robustness)

    def payment(
        self,
        reward: np.ndarray,
        robustness: Mapping[str, np.ndarray],
        present: np.ndarray,
        ending: np.ndarray,
        potential: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """What one step pays each row and the rows' new potential: ``reward`` (the formulas
        paid ``every_step``, :meth:`score`'s), plus :meth:`end_reward` where ``ending``, plus the
        change of :meth:`potential` since ``potential`` (each row's at its previous step) for the
        rows ``present``; the others keep their potential. ``present``, ``ending``: bool, the
        batch shape."""
        if self.at_end and ending.any():
            reward = reward + np.where(ending, self.end_reward(robustness), 0.0)
        if self.progress:
            new_potential = np.where(present, self.potential(robustness), potential)
            reward = reward + new_potential - potential
            potential = new_potential
        return reward, potential

    def window_buffer(self, batch_shape: tuple[int, ...] = ()) -> SignalWindow:
        """An incremental window of this spec's signals for ``batch_shape`` traces."""
        return SignalWindow(self, batch_shape)


def _weighted(formulas: Sequence[SpecFormula], robustness: Mapping[str, np.ndarray]) -> np.ndarray | float:
    """``sum_j c_j * clip(rho_j)`` over ``formulas``."""
    total: np.ndarray | float = 0.0
    for f in formulas:
        total = total + f.weight * f.clipped(robustness[f.name])
    return total


class SignalWindow:
    """The last ``spec.window`` steps of a spec's signals, pushed one step at a time.

    ``push`` takes each signal's value at the new step, shape ``batch_shape`` (e.g. one value per
    agent); ``reward()`` evaluates :meth:`Spec.reward` on the steps kept so far.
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
        return self.spec.reward(self._views())

    def score(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """:meth:`Spec.score` of the kept steps: the reward and each formula's robustness."""
        return self.spec.score(self._views())

    def __deepcopy__(self, memo: dict) -> SignalWindow:
        """A copy of the buffers that shares the (immutable) spec."""
        twin = SignalWindow.__new__(SignalWindow)
        twin.spec, twin.batch_shape, twin._names, twin.count = self.spec, self.batch_shape, self._names, self.count
        twin._end = self._end
        twin._buffers = {n: b.copy() for n, b in self._buffers.items()}
        return twin

    def robustness(self) -> dict[str, np.ndarray]:
        return self.spec.robustness(self._views())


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
        reward, robustness = windows[members[0]].spec.score(stacked)
        for k, index in enumerate(members):
            results[index] = (reward[k], {name: rho[k] for name, rho in robustness.items()})
    return results


# ----------------------------------------------------------------------------- loading


def _number(value: object, where: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise STLError(f"{where} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise STLError(f"{where} must be positive, got {value!r}")
    return float(value)


def _formula_lines(text: str) -> list[int | None]:
    """File line (1-based) of each ``formulas[i].formula`` value, for error messages."""
    try:
        root = yaml.compose(text)
    except yaml.YAMLError:
        return []
    if not isinstance(root, yaml.MappingNode):
        return []
    for key, value in root.value:
        if key.value == "formulas" and isinstance(value, yaml.SequenceNode):
            lines: list[int | None] = []
            for item in value.value:
                found = None
                if isinstance(item, yaml.MappingNode):
                    for k, v in item.value:
                        if k.value == "formula":
                            found = v.start_mark.line + 1
                lines.append(found)
            return lines
    return []


def load_spec(path_or_mapping: str | Path | Mapping) -> Spec:
    """Load a spec from a YAML file path or an already-parsed mapping; errors name the key."""
    lines: list[int | None] = []
    if isinstance(path_or_mapping, Mapping):
        data, source = path_or_mapping, "<mapping>"
    elif isinstance(path_or_mapping, (str, Path)):
        path = Path(path_or_mapping)
        source = str(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise STLError(f"cannot read spec file {source}: {exc.strerror}") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise STLError(f"{source}: not valid YAML: {exc}") from None
        lines = _formula_lines(text)
    else:
        raise STLError(f"load_spec takes a path or a mapping, got {type(path_or_mapping).__name__}")
    return _build_spec(data, source, lines)


def _build_spec(data: object, source: str, lines: list[int | None]) -> Spec:
    if not isinstance(data, Mapping):
        raise STLError(f"{source}: a spec is a mapping with keys {sorted(_SPEC_KEYS)}")
    unknown = sorted(set(data) - _SPEC_KEYS)
    if unknown:
        raise STLError(f"{source}: unknown key(s) {unknown}; allowed: {sorted(_SPEC_KEYS)}")
    for key in ("name", "window", "formulas"):
        if key not in data:
            raise STLError(f"{source}: missing required key {key!r}")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise STLError(f"{source}: 'name' must be a non-empty string")
    window = data["window"]
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        raise STLError(f"{source}: 'window' must be an integer >= 1 (steps), got {window!r}")
    bias = _number(data.get("bias", 0.0), f"{source}: 'bias'")
    team_share = _number(data.get("team_share", 0.0), f"{source}: 'team_share'")
    if not 0.0 <= team_share <= 1.0:
        raise STLError(f"{source}: 'team_share' must be in [0, 1], got {team_share!r}")
    credit = data.get("credit", "own")
    if credit not in CREDITS:
        raise STLError(f"{source}: 'credit' must be one of {list(CREDITS)}, got {credit!r}")
    if credit == "difference" and team_share:
        raise STLError(f"{source}: 'credit: difference' replaces sharing; set 'team_share' to 0 or drop it")
    default_clip = math.inf if data.get("clip") is None else _number(data["clip"], f"{source}: 'clip'", positive=True)
    try:
        constants = check_constants(data.get("constants") or {})
    except STLError as exc:
        raise STLError(f"{source}: 'constants': {exc}") from None
    signals = data.get("signals") or {}
    if isinstance(signals, list):
        signals = {str(n): "" for n in signals}
    if not isinstance(signals, Mapping):
        raise STLError(f"{source}: 'signals' must map each signal name to its description")
    clashes = sorted(set(signals) & set(constants))
    if clashes:
        raise STLError(f"{source}: {clashes} declared both as signals and as constants")
    shield = data.get("shield") or {}
    if not isinstance(shield, Mapping) or set(shield) - _SHIELD_KEYS:
        raise STLError(f"{source}: 'shield' must be a mapping with keys {sorted(_SHIELD_KEYS)}, got {shield!r}")
    settings = {}
    if "gamma" in shield:
        gamma = _number(shield["gamma"], f"{source}: 'shield.gamma'", positive=True)
        if gamma > 1:
            raise STLError(f"{source}: 'shield.gamma' must be in (0, 1], got {gamma!r}")
        settings["gamma"] = gamma
    if "cut_in_margin" in shield:
        margin = _number(shield["cut_in_margin"], f"{source}: 'shield.cut_in_margin'")
        if margin < 0:
            raise STLError(f"{source}: 'shield.cut_in_margin' must be >= 0, got {margin!r}")
        settings["cut_in_margin"] = margin
    shield = settings
    entries = data["formulas"]
    if not isinstance(entries, list) or not entries:
        raise STLError(f"{source}: 'formulas' must be a non-empty list")

    formulas: list[SpecFormula] = []
    for index, entry in enumerate(entries):
        where = f"{source}: formulas[{index}]"
        if not isinstance(entry, Mapping):
            raise STLError(f"{where} must be a mapping with keys {sorted(_FORMULA_KEYS)}")
        unknown = sorted(set(entry) - _FORMULA_KEYS)
        if unknown:
            raise STLError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(_FORMULA_KEYS)}")
        for key in _REQUIRED_FORMULA_KEYS:
            if key not in entry:
                raise STLError(f"{where}: missing required key {key!r}")
        fname = entry["name"]
        if not isinstance(fname, str) or not fname:
            raise STLError(f"{where}: 'name' must be a non-empty string")
        where = f"{where} {fname!r}"
        if any(f.name == fname for f in formulas):
            raise STLError(f"{where}: duplicate formula name")
        if entry["role"] not in ROLES:
            raise STLError(f"{where}: 'role' must be one of {list(ROLES)}, got {entry['role']!r}")
        weight = _number(entry["weight"], f"{where}: 'weight'")
        clip = default_clip if entry.get("clip") is None else _number(entry["clip"], f"{where}: 'clip'", positive=True)
        text = entry["formula"]
        if not isinstance(text, str):
            raise STLError(f"{where}: 'formula' must be a string")
        line = lines[index] if index < len(lines) else None
        try:
            formula = parse(text, constants)
        except STLSyntaxError as exc:
            at = f" (formula starts at file line {line})" if line else ""
            raise exc.with_source(f"{where}{at}") from None
        undeclared = sorted(formula.signals - set(signals)) if signals else []
        if undeclared:
            raise STLError(
                f"{where} reads undeclared signal(s) {undeclared}; the spec declares: {', '.join(sorted(signals))}"
            )
        paid = entry.get("paid", "every_step")
        if paid not in PAID:
            raise STLError(f"{where}: 'paid' must be one of {list(PAID)}, got {paid!r}")
        if paid != "every_step" and entry["role"] == "safety":
            raise STLError(f"{where}: a safety formula is paid every_step (the shield keeps it at every step)")
        formulas.append(
            SpecFormula(fname, formula, weight, entry["role"], clip, str(entry.get("description", "")), paid)
        )

    if credit == "difference" and not any(f.role == "task" for f in formulas):
        raise STLError(f"{source}: 'credit: difference' credits the task formulas, and the spec has none")
    return Spec(
        name=name,
        window=window,
        formulas=tuple(formulas),
        bias=bias,
        constants=constants,
        signals={str(k): str(v) for k, v in signals.items()},
        description=str(data.get("description", "")),
        source=source,
        shield=dict(shield),
        team_share=team_share,
        credit=credit,
    )
