"""Scenario STL specification files (YAML): their format, loading and checking.

A spec file::

    name: traffic_jam
    window: 25            # L: the reward looks at the last L steps (fewer at episode start)
    bias: 0.0             # b
    clip: 50.0            # optional: each robustness is clipped to [-clip, clip] in the reward
    team_share: 0.0       # optional, in [0, 1]: the share of the team's mean in each agent's reward
    credit: own           # optional: own (default) or difference (difference rewards: stlmarl.stl.reward)
    constants: {eps_1: 2.0, H: 24}
    shield: {gamma: 0.5, cut_in_margin: 5.0}  # optional: the shield's CBF decay rate, lane-change margin, backup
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
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal, NoReturn

import numpy as np
from pydantic import Field
from pydantic.dataclasses import dataclass as pdataclass

from stlmarl.checks import (
    STRICT,
    Finite,
    Fraction,
    InputError,
    Name,
    PositiveFinite,
    YamlFile,
    check,
    field_names,
    key_path,
)

from .errors import STLError, STLSyntaxError
from .formula import Formula, parse
from .parser import check_constants

ROLES = ("task", "safety")
#: when a formula's robustness is paid: at every step over the window; once, at the agent's last step;
#: or that last value as it accrues, step by step
PAID = ("every_step", "at_end", "progress")
#: how an agent is credited for the task formulas: its own rows' payment, or its difference reward
CREDITS = ("own", "difference")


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
    #: shield settings (:class:`ShieldSettings`, the keys given): ``gamma`` in (0, 1], the CBF
    #: decay rate, ``cut_in_margin`` and ``backup`` (see :mod:`stlmarl.shield`)
    shield: Mapping[str, float | str] = field(default_factory=dict)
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


@pdataclass(config=STRICT)
class SpecFile:
    """What a spec file holds, each key's type, bounds and default (the schema
    :func:`load_spec` checks; ``docs/spec-reference.md`` says what each key means)."""

    name: Name
    window: Annotated[int, Field(ge=1)]  # steps
    formulas: Annotated[list, Field(min_length=1)]  # of FormulaEntry
    description: str = ""
    bias: Finite = 0.0
    clip: PositiveFinite | None = None  # every formula's, unless it sets its own
    team_share: Annotated[float, Field(ge=0, le=1)] = 0.0
    credit: Literal[CREDITS] = "own"
    constants: dict | None = None
    signals: dict | list | None = None  # name -> description (or a list of names)
    shield: dict | None = None  # ShieldSettings


@pdataclass(config=STRICT)
class FormulaEntry:
    """One entry of a spec file's ``formulas``."""

    name: Name
    formula: str
    weight: Finite
    role: Literal[ROLES]
    clip: PositiveFinite | None = None
    paid: Literal[PAID] = "every_step"
    description: str = ""


@pdataclass(config=STRICT)
class ShieldSettings:
    """A spec file's ``shield:`` section (:mod:`stlmarl.shield`)."""

    gamma: Fraction | None = None  # the CBF decay rate, in (0, 1]
    cut_in_margin: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None  # [m]
    # what an agent can always fall back on: brake (the default) or, for MPE particles, coast
    # (envs.mpe.model: the barrier signal is then coast_gap instead of brake_gap)
    backup: Literal["brake", "coast"] | None = None


def load_spec(path_or_mapping: str | Path | Mapping) -> Spec:
    """Load a spec from a YAML file path or an already-parsed mapping, checked: a bad key is an
    :class:`STLError` that names it (``formulas[2].weight``) and, in a file, its line and column;
    a formula's syntax error is located in the file and in the formula's text."""
    if isinstance(path_or_mapping, Mapping):
        data, file, source = path_or_mapping, None, "<mapping>"
    elif isinstance(path_or_mapping, (str, Path)):
        source = str(path_or_mapping)
        try:
            file = YamlFile.read(path_or_mapping, "spec file")
        except InputError as exc:
            raise STLError(str(exc)) from None
        data = file.data
    else:
        raise STLError(f"load_spec takes a path or a mapping, got {type(path_or_mapping).__name__}")
    if not isinstance(data, Mapping):
        raise STLError(f"{source}: a spec is a mapping with keys {', '.join(field_names(SpecFile))}")
    try:
        return _build_spec(data, source, file)
    except InputError as exc:
        raise STLError(str(exc) if exc.where else f"{source}: {exc}") from None


def _build_spec(data: Mapping, source: str, file: YamlFile | None) -> Spec:
    def fail(path: tuple[str | int, ...], message: str) -> NoReturn:
        raise InputError(key_path(*path), message, file.where(path) if file else "")

    top = check(SpecFile, data, source=file)
    if top.credit == "difference" and top.team_share:
        fail(("credit",), "'credit: difference' replaces sharing; set 'team_share' to 0 or drop it")
    try:
        constants = check_constants(top.constants or {})
    except STLError as exc:
        fail(("constants",), str(exc))
    signals = top.signals or {}
    if isinstance(signals, list):
        signals = {str(n): "" for n in signals}
    clashes = sorted(set(signals) & set(constants))
    if clashes:
        fail(("signals",), f"{clashes} declared both as signals and as constants")
    shield = check(ShieldSettings, top.shield or {}, "shield", source=file, at=("shield",))
    formulas: list[SpecFormula] = []
    for index, entry in enumerate(top.formulas):
        at = ("formulas", index)
        item = check(FormulaEntry, entry, key_path(*at), source=file, at=at)
        if any(f.name == item.name for f in formulas):
            fail((*at, "name"), f"duplicate formula name {item.name!r}")
        try:
            formula = parse(item.formula, constants)
        except STLSyntaxError as exc:
            line = file.node((*at, "formula")).start_mark.line + 1 if file else None
            at_line = f" (formula starts at file line {line})" if line else ""
            raise exc.with_source(f"{source}: formulas[{index}] {item.name!r}{at_line}") from None
        undeclared = sorted(formula.signals - set(signals)) if signals else []
        if undeclared:
            fail(
                (*at, "formula"),
                f"{item.name!r} reads undeclared signal(s) {undeclared}; "
                f"the spec declares: {', '.join(sorted(signals))}",
            )
        if item.paid != "every_step" and item.role == "safety":
            fail((*at, "paid"), f"{item.name!r}: a safety formula is paid every_step (the shield keeps it always)")
        clip = item.clip if item.clip is not None else (top.clip if top.clip is not None else math.inf)
        formulas.append(SpecFormula(item.name, formula, item.weight, item.role, clip, item.description, item.paid))
    if top.credit == "difference" and not any(f.role == "task" for f in formulas):
        fail(("credit",), "'credit: difference' credits the task formulas, and the spec has none")
    return Spec(
        name=top.name,
        window=top.window,
        formulas=tuple(formulas),
        bias=top.bias,
        constants=constants,
        signals={str(k): "" if v is None else str(v) for k, v in signals.items()},
        description=top.description,
        source=source,
        shield={k: v for k, v in dataclasses.asdict(shield).items() if v is not None},
        team_share=top.team_share,
        credit=top.credit,
    )
