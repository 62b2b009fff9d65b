"""Export formulas to rtamt, the reference monitor the engine is tested and benchmarked against.

rtamt (a dev dependency) is imported lazily. rtamt has no ``min``/``max`` functions: they are
written as ``(a + b -+ abs(a - b)) / 2``, equal up to rounding for finite values (``inf - inf``
makes them NaN). It has no ``true``/``false`` and no ``[a, inf]`` windows with ``a > 0``: such
formulas raise :class:`STLError`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike

from . import syntax as s
from .errors import STLError
from .formula import Formula


def _num(value: float) -> str:
    return repr(float(value))


def _interval(i: s.Interval) -> str:
    if i.hi is None:
        if i.lo:
            raise STLError("rtamt has no [a, inf] window with a > 0")
        return ""
    return f"[{i.lo}:{i.hi}]"


def to_rtamt(node: s.Node | s.Expr | Formula) -> str:
    """``node`` in rtamt's STL syntax (fully parenthesized)."""
    if isinstance(node, Formula):
        node = node.node
    match node:
        case s.Number(value=v) | s.Constant(value=v):
            return _num(v) if v >= 0 else f"(0 - {_num(-v)})"
        case s.Signal(name=name):
            return name
        case s.Neg(operand=e):
            return f"(0 - {to_rtamt(e)})"
        case s.BinOp(op="**", left=a, right=b):
            return f"pow({to_rtamt(a)}, {to_rtamt(b)})"
        case s.BinOp(op=op, left=a, right=b):
            return f"({to_rtamt(a)} {op} {to_rtamt(b)})"
        case s.Call(func="abs" | "sqrt", args=(a,)):
            return f"{node.func}({to_rtamt(a)})"
        case s.Call(func="min" | "max", args=(a, *rest)):
            sign = "+" if node.func == "max" else "-"
            out = to_rtamt(a)
            for arg in rest:
                b = to_rtamt(arg)
                out = f"(({out} + {b} {sign} abs({out} - {b})) / 2)"
            return out
        case s.Predicate(lhs=a, op=op, rhs=b):
            return f"({to_rtamt(a)} {op} {to_rtamt(b)})"
        case s.Not(operand=f):
            return f"(not {to_rtamt(f)})"
        case s.And(left=a, right=b):
            return f"({to_rtamt(a)} and {to_rtamt(b)})"
        case s.Or(left=a, right=b):
            return f"({to_rtamt(a)} or {to_rtamt(b)})"
        case s.Implies(left=a, right=b):
            return f"({to_rtamt(a)} -> {to_rtamt(b)})"
        case s.Always(interval=i, operand=f):
            return f"(always{_interval(i)}({to_rtamt(f)}))"
        case s.Eventually(interval=i, operand=f):
            return f"(eventually{_interval(i)}({to_rtamt(f)}))"
        case s.Until(interval=i, left=a, right=b):
            return f"({to_rtamt(a)} until{_interval(i)} {to_rtamt(b)})"
    raise STLError(f"rtamt cannot express {s.to_text(node)}")


def rtamt_robustness_signal(formula: Formula, signals: Mapping[str, ArrayLike]) -> np.ndarray:
    """rtamt's discrete-time offline robustness of one trace (signals ``[T]``): ``[T]``.

    A fresh rtamt specification is built per call: rtamt keeps state between evaluations of one
    specification object (rtamt issue #85).
    """
    import rtamt

    text = to_rtamt(formula)
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for name in sorted(formula.signals):
        spec.declare_var(name, "float")
    spec.spec = text
    spec.parse()
    length = len(next(iter(signals.values())))
    dataset = {"time": list(range(length))}
    for name in sorted(formula.signals):
        dataset[name] = [float(v) for v in np.asarray(signals[name], dtype=float)]
    return np.array([value for _, value in spec.evaluate(dataset)], dtype=np.float64)
