"""Formula text for the rtamt oracle, made without the project's parser or exporter.

:func:`print_formula` prints a hypothesis syntax tree as text, in our syntax or rtamt's: the two
differ only in spelling (``[a, b]`` / ``[a:b]``, and ``min``/``max``, which rtamt lacks, written
as ``(a + b -/+ abs(a - b)) / 2``). :func:`rtamt_syntax` respells a formula text written for
our parser (named constants substituted, ``x ** 2`` as ``pow(x, 2)``, ``min``/``max`` as above),
so rtamt reads the same text our parser reads. :func:`rtamt_signal` evaluates with rtamt.

One rtamt quirk a text oracle must respect: rtamt 0.4.10 groups ``x - y + z`` as ``x - (y + z)``
(``tests/stl/test_rtamt_oracle.py::test_rtamt_groups_minus_plus_to_the_right`` pins it), so
written formulas compared with it must not chain ``-`` and ``+`` without parentheses (ours and
the spec files' do not); the printer parenthesizes everything.
"""

from __future__ import annotations

import re

import numpy as np

from stlmarl.stl import syntax as s


def _interval(i: s.Interval, dialect: str) -> str:
    if i.hi is None:
        assert i.lo == 0, "rtamt has no [a, inf] window with a > 0"
        return ""
    return f"[{i.lo}:{i.hi}]" if dialect == "rtamt" else f"[{i.lo}, {i.hi}]"


def _min_max(func: str, args: list[str]) -> str:
    """``max(a, b) = (a + b + |a - b|) / 2``, ``min`` with ``-``; every operand parenthesized:
    rtamt 0.4.10 reads ``x - y + z`` as ``x - (y + z)``."""
    sign = "+" if func == "max" else "-"
    out = args[0]
    for b in args[1:]:
        out = f"((({out}) + ({b}) {sign} abs(({out}) - ({b}))) / 2)"
    return out


def print_formula(node, dialect: str = "ours") -> str:
    """Fully parenthesized text of a syntax tree (``dialect``: ``"ours"`` or ``"rtamt"``)."""

    def p(n) -> str:
        return print_formula(n, dialect)

    match node:
        case s.Number(value=v):
            return repr(float(v)) if v >= 0 else f"(0 - {float(-v)!r})"
        case s.Signal(name=name):
            return name
        case s.Neg(operand=e):
            return f"(0 - {p(e)})"
        case s.BinOp(op=op, left=a, right=b):
            return f"({p(a)} {op} {p(b)})"
        case s.Call(func="abs", args=(a,)):
            return f"abs({p(a)})"
        case s.Call(func=("min" | "max") as func, args=args):
            printed = [p(a) for a in args]
            return _min_max(func, printed) if dialect == "rtamt" else f"{func}({', '.join(printed)})"
        case s.Predicate(lhs=a, op=op, rhs=b):
            return f"({p(a)} {op} {p(b)})"
        case s.Not(operand=f):
            return f"(not {p(f)})"
        case s.And(left=a, right=b):
            return f"({p(a)} and {p(b)})"
        case s.Or(left=a, right=b):
            return f"({p(a)} or {p(b)})"
        case s.Implies(left=a, right=b):
            return f"({p(a)} -> {p(b)})"
        case s.Always(interval=i, operand=f):
            return f"(always{_interval(i, dialect)} ({p(f)}))"
        case s.Eventually(interval=i, operand=f):
            return f"(eventually{_interval(i, dialect)} ({p(f)}))"
        case s.Until(interval=i, left=a, right=b):
            return f"({p(a)} until{_interval(i, dialect)} {p(b)})"
    raise TypeError(f"no text for {node!r}")


def _closing(text: str, start: int) -> int:
    """Index of the parenthesis closing the one at ``start``."""
    depth = 0
    for k in range(start, len(text)):
        depth += {"(": 1, ")": -1}.get(text[k], 0)
        if depth == 0:
            return k
    raise ValueError(f"unbalanced parentheses in {text!r}")


def _split_arguments(inner: str) -> list[str]:
    parts, depth, last = [], 0, 0
    for k, char in enumerate(inner):
        depth += {"(": 1, ")": -1}.get(char, 0)
        if char == "," and depth == 0:
            parts.append(inner[last:k].strip())
            last = k + 1
    return [*parts, inner[last:].strip()]


def rtamt_syntax(text: str, constants: dict[str, float] | None = None) -> str:
    """Respell a formula written for our parser in rtamt's syntax (see the module docstring)."""
    for name, value in sorted((constants or {}).items(), key=lambda kv: -len(kv[0])):
        text = re.sub(rf"\b{re.escape(name)}\b", repr(float(value)), text)
    text = re.sub(r"\[\s*([\d.]+)\s*,\s*([\d.]+)\s*\]", lambda m: f"[{int(float(m[1]))}:{int(float(m[2]))}]", text)
    text = re.sub(r"([\w.]+)\s*\*\*\s*([\w.]+)", r"pow(\1, \2)", text)
    while match := re.search(r"\b(min|max)\(", text):
        open_at = match.end() - 1
        close_at = _closing(text, open_at)
        args = [rtamt_syntax(a) for a in _split_arguments(text[open_at + 1 : close_at])]
        text = text[: match.start()] + _min_max(match[1], args) + text[close_at + 1 :]
    return " ".join(text.split())


def rtamt_signal(text: str, signals: dict[str, np.ndarray]) -> np.ndarray:
    """rtamt's discrete-time offline robustness of ``text`` over one trace (signals ``[T]``).
    A fresh specification per call (rtamt keeps state between evaluations, its issue #85)."""
    import rtamt

    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for name in sorted(signals):
        spec.declare_var(name, "float")
    spec.spec = text
    spec.parse()
    length = len(next(iter(signals.values())))
    dataset = {"time": list(range(length)), **{k: [float(v) for v in np.asarray(x, float)] for k, x in signals.items()}}
    return np.array([value for _, value in spec.evaluate(dataset)], dtype=np.float64)
