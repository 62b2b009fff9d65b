"""Control barrier functions read off a spec's safety formulas (no second copy of the rule).

Every conjunct of shape ``always[0, b] (h >= c)`` (or ``h > c``, ``c <= h``, ...; ``b`` any bound,
or none) of a safety formula becomes one barrier whose value is that predicate's robustness,
``h - c``: the set ``h - c >= 0`` is what the shield keeps invariant. Conjunctions inside or
outside ``always`` are split. Anything else (``or``, ``not``, ``eventually``, ``until``, nested or
delayed ``always``) cannot be enforced one step at a time and is rejected, naming the formula.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from stlmarl.stl import Formula, Spec, STLError, Trace
from stlmarl.stl import syntax as s


@dataclass(frozen=True)
class Barrier:
    """One barrier ``h - c``: ``name`` is ``<formula name>[<conjunct index>]``."""

    name: str
    formula: Formula  # the predicate ``h >= c``; its robustness is the barrier value

    def value(self, signals: Mapping[str, np.ndarray] | Trace) -> np.ndarray:
        """The barrier for per-agent signals ``[..., N]`` (or a one-step :class:`Trace` of them,
        ``[..., N, 1]``) -> ``[..., N]``."""
        if not isinstance(signals, Trace):
            signals = {k: np.asarray(signals[k])[..., None] for k in self.formula.signals}
        return self.formula.robustness(signals, 0)


def _conjuncts(node: s.Node) -> list[s.Node]:
    if isinstance(node, s.And):
        return _conjuncts(node.left) + _conjuncts(node.right)
    return [node]


def extract_barriers(spec: Spec) -> tuple[Barrier, ...]:
    """The barriers of all of ``spec.safety``; :class:`STLError` for a shape the shield can't enforce."""
    barriers: list[Barrier] = []
    if not spec.safety:
        raise STLError(f"spec {spec.name!r} has no safety formula (role: safety) for the shield")
    for entry in spec.safety:
        for part in _conjuncts(entry.formula.node):
            if not (isinstance(part, s.Always) and part.interval.lo == 0):
                raise STLError(
                    f"safety formula {entry.name!r}: the shield enforces conjunctions of "
                    f"'always[0, b] (h >= c)'; cannot enforce {s.to_text(part)}"
                )
            for predicate in _conjuncts(part.operand):
                if not isinstance(predicate, s.Predicate):
                    raise STLError(
                        f"safety formula {entry.name!r}: inside 'always' the shield needs "
                        f"comparisons joined by 'and'; cannot enforce {s.to_text(predicate)}"
                    )
                barriers.append(Barrier(f"{entry.name}[{len(barriers)}]", Formula(predicate)))
    return tuple(barriers)
