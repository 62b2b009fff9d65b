"""Scenario STL specification files (YAML): their format, loading and checking.

A spec file::

    name: traffic_jam
    window: 25            # L: the reward looks at the last L steps (fewer at episode start)
    bias: 0.0             # b
    clip: 50.0            # optional: each robustness is clipped to [-clip, clip] in the reward
    team_share: 0.0       # optional, in [0, 1]: the share of the team's mean in each agent's reward
    credit: own           # optional: own (default) or difference (difference rewards: stlmarl.stl.reward)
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

A spec is what the file says: its formulas with their weights, roles and payment modes, the
window, the bias, the team share and the credit; what it pays an agent step by step is
:mod:`stlmarl.stl.reward`. Errors name the file, the key and, for a formula, its line and column.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .errors import STLError, STLSyntaxError
from .formula import Formula, parse
from .parser import check_constants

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
    #: in [0, 1]: the team's mean reward's share in each agent's training reward (:func:`stlmarl.stl.reward.team_mix`)
    team_share: float = 0.0
    #: one of CREDITS: ``difference`` trains each agent on its difference reward
    #: (:class:`stlmarl.stl.reward.DifferenceCredit`)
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
        """The formulas paid once, at an agent's last step (``paid: at_end``;
        :func:`stlmarl.stl.reward.end_payment`)."""
        return tuple(f for f in self.formulas if f.paid == "at_end")

    @functools.cached_property
    def progress(self) -> tuple[SpecFormula, ...]:
        """The formulas paid as they progress (``paid: progress``; :func:`stlmarl.stl.reward.potential`)."""
        return tuple(f for f in self.formulas if f.paid == "progress")

    @functools.cached_property
    def signal_names(self) -> frozenset[str]:
        """The signals the formulas read."""
        return frozenset().union(*(f.formula.signals for f in self.formulas))

    @functools.cached_property
    def nan_checked_signals(self) -> frozenset[str]:
        """The signals any formula needs scanned for NaN on input."""
        return frozenset().union(*(f.formula.nan_check for f in self.formulas))

    def __getitem__(self, name: str) -> SpecFormula:
        for f in self.formulas:
            if f.name == name:
                return f
        raise KeyError(f"spec {self.name!r} has no formula {name!r}; formulas: {[f.name for f in self.formulas]}")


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
