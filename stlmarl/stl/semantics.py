"""Quantitative (robustness) semantics of STL over discrete-time partial traces.

Conventions (rtamt's discrete-time offline semantics, so rtamt serves as the test oracle):

* A trace is a mapping ``signal name -> array [..., T]``: time is the last axis, one sample per
  step, any leading batch axes; all signals broadcast together (numpy rules). The trace has
  ``n = T`` samples, times ``0 .. n-1``.
* ``lhs >= rhs`` and ``lhs > rhs`` have robustness ``lhs - rhs``; ``lhs <= rhs`` and ``lhs < rhs``
  have ``rhs - lhs`` (strict and non-strict comparisons coincide). ``true`` is ``+inf``,
  ``false`` is ``-inf``; ``not`` negates; ``and``/``or`` are min/max; ``a -> b`` is
  ``max(-a, b)``.
* ``G[a,b] phi`` at ``t`` is the min of ``phi`` over ``[t+a, min(t+b, n-1)]`` and ``+inf`` if that
  window is empty (``t+a > n-1``); ``F[a,b]`` is the max, ``-inf`` when empty. A missing upper
  bound (``hi is None``, written ``inf`` or no interval at all) runs to the end of the trace.
* ``phi U[a,b] psi`` at ``t`` is the max over ``s`` in ``[t+a, min(t+b, n-1)]`` of
  ``min(psi(s), min of phi over [t, s-1])``: ``phi`` must hold on the half-open ``[t, s)``; with
  ``s = t`` (``a = 0``) only ``psi(t)`` counts. ``-inf`` when no ``s`` exists.
* ``+inf``/``-inf`` signal values are legal and follow min/max. NaN is never legal: a NaN input
  signal, or a predicate whose arithmetic gives NaN (``0/0``, ``inf - inf``, ``sqrt(-1)``), raises
  :class:`STLError`.

Cost: predicates and boolean operators are one numpy operation per node; bounded ``G``/``F`` use
a sliding-window min/max vectorized over the batch (doubling for windows up to
``windows.DOUBLING_MAX_WIDTH`` steps, scipy's O(n) ``minimum_filter1d``/``maximum_filter1d`` beyond),
unbounded ones a cumulative min/max; unbounded
``U`` is an associative scan (O(n log n), ``log2 n`` vector steps), bounded ``U[a,b]`` a loop
over the ``b + 1`` offsets of the window. Nothing loops over samples or batch entries in Python.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field

import numpy as np

from . import syntax as s
from .errors import STLError
from .windows import INF, until, window, window_at


@dataclass(frozen=True)
class Trace:
    """Validated input signals: float64 arrays that broadcast to ``shape`` (``[..., T]``).

    ``cache`` holds the values of sub-expressions a formula uses more than once, for one
    evaluation (:meth:`fresh` gives an empty one).
    """

    arrays: Mapping[str, np.ndarray]
    shape: tuple[int, ...]
    cache: dict = field(default_factory=dict, compare=False, repr=False)

    def fresh(self) -> Trace:
        return Trace(self.arrays, self.shape)

    @property
    def length(self) -> int:
        return self.shape[-1]


def prepare_trace(signals: Mapping[str, object], names: Iterable[str], nan_check: Iterable[str] | None = None) -> Trace:
    """Check and convert the signals a formula reads; every problem is an :class:`STLError`.

    ``names`` are the signals that must be present. A formula that reads no signal takes its
    shape from all given signals. ``nan_check`` (default: all of ``names``) are scanned for NaN
    here; the others need not be, because every predicate checks its value and NaN propagates
    through all arithmetic but ``**`` (see :func:`nan_masking_signals`).
    """
    if not isinstance(signals, Mapping):
        raise STLError(f"signals must be a mapping name -> array [..., T], got {type(signals).__name__}")
    names = sorted(names)
    missing = [n for n in names if n not in signals]
    if missing:
        raise STLError(
            f"missing signal(s) {', '.join(map(repr, missing))}; the formula reads "
            f"{', '.join(names)}; given signals: {', '.join(map(str, sorted(signals))) or 'none'}"
        )
    arrays: dict[str, np.ndarray] = {}
    nan_check = set(names if nan_check is None else nan_check)
    for name in names:
        try:
            value = np.asarray(signals[name], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise STLError(f"signal {name!r} is not a numeric array: {exc}") from None
        if value.ndim == 0:
            raise STLError(f"signal {name!r} is a scalar; signals have shape [..., T] (time last)")
        if name in nan_check:
            _check_signal_nan(name, value)
        arrays[name] = value
    shapes = {n: a.shape for n, a in arrays.items()}
    if not arrays:
        shapes = {n: np.shape(v) for n, v in signals.items()}
        if not shapes:
            raise STLError("the formula reads no signal: pass at least one signal to fix the trace length")
    distinct = set(shapes.values())
    try:
        shape = distinct.pop() if len(distinct) == 1 else tuple(np.broadcast_shapes(*distinct))
    except ValueError:
        detail = ", ".join(f"{n}: {list(sh)}" for n, sh in shapes.items())
        raise STLError(f"signal shapes do not broadcast together ({detail})") from None
    if len(shape) == 0 or shape[-1] == 0:
        raise STLError(f"the trace is empty: signals broadcast to shape {list(shape)}, need [..., T>=1]")
    return Trace(arrays, shape)


#: evaluate big batches this many samples at a time, so that every intermediate array of a
#: chunk stays in the CPU's L2 cache (about 2x faster than whole-batch passes at 1024 x 150).
CHUNK_SAMPLES = 2**15


def in_chunks(fn: Callable[[Trace], np.ndarray], trace: Trace, keep_time: bool) -> np.ndarray:
    """``fn(trace)`` evaluated over slices of the flattened batch, results stitched together.

    ``keep_time``: ``fn`` returns ``[..., T]`` (else ``[...]``). An error in a chunk is re-raised
    from the whole trace, so that its message gives the index in the caller's arrays.
    """
    n = trace.length
    batch = math.prod(trace.shape[:-1])
    rows = max(1, CHUNK_SAMPLES // n)
    if batch <= rows:
        return fn(trace)
    flat = {k: np.broadcast_to(a, trace.shape).reshape(batch, n) for k, a in trace.arrays.items()}
    out = np.empty((batch, n) if keep_time else (batch,))
    try:
        for start in range(0, batch, rows):
            stop = min(start + rows, batch)
            out[start:stop] = fn(Trace({k: v[start:stop] for k, v in flat.items()}, (stop - start, n)))
    except STLError:
        fn(trace)  # raises the same error, located in the caller's shape
        raise
    return out.reshape(trace.shape if keep_time else trace.shape[:-1])


def _check_signal_nan(name: str, value: np.ndarray) -> None:
    if np.isnan(value).any():
        where = tuple(int(i) for i in np.argwhere(np.isnan(value))[0])
        raise STLError(f"signal {name!r} contains NaN (first at index {where})")


def nan_masking_signals(node: s.Node | s.Expr) -> frozenset[str]:
    """Signals under a ``**``: ``nan ** 0`` and ``1 ** nan`` are 1, so a NaN there would not
    reach the predicate's value and must be caught on input."""
    return frozenset().union(*(s.signal_names(n) for n in s.walk(node) if isinstance(n, s.BinOp) and n.op == "**"))


# ----------------------------------------------------------------------------- expressions

ExprFn = Callable[[Trace], "np.ndarray | float"]
FormulaFn = Callable[[Trace], np.ndarray]
AtFn = Callable[[Trace, int], np.ndarray]

_BINARY = {"+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide, "**": np.power}
_CALLS = {"abs": np.abs, "sqrt": np.sqrt}


#: while a formula compiles: its repeated sub-expressions -> cache keys (see compile_formula)
_SHARED: ContextVar[dict | None] = ContextVar("stl_shared_subexpressions", default=None)


def repeated_subexpressions(node: s.Node) -> dict[s.Expr, int]:
    """Arithmetic sub-expressions that read signals and occur more than once (e.g. ``speed ** 2``
    in three conjuncts): each is computed once per evaluation."""
    counts = Counter(n for n in s.walk(node) if isinstance(n, (s.BinOp, s.Call, s.Neg)) and s.signal_names(n))
    return {n: i for i, n in enumerate(k for k, c in counts.items() if c > 1)}


def compile_expr(expr: s.Expr) -> ExprFn:
    """A function of the trace computing ``expr``; constant sub-expressions are folded, repeated
    ones computed once per evaluation."""
    fn = _compile_expr(expr)
    key = (_SHARED.get() or {}).get(expr)
    if key is None:
        return fn

    def shared(trace: Trace):
        cache = trace.cache
        if key not in cache:
            cache[key] = fn(trace)
        return cache[key]

    return shared


def _compile_expr(expr: s.Expr) -> ExprFn:
    match expr:
        case s.Number(value=v) | s.Constant(value=v):
            return lambda trace, v=float(v): v
        case s.Signal(name=name):
            return lambda trace: trace.arrays[name]
        case s.Neg(operand=e):
            fn = compile_expr(e)
            return _fold(lambda trace: np.negative(fn(trace)), e)
        case s.BinOp(op="**", left=a, right=s.Number(value=2.0)):
            fa = compile_expr(a)  # np.square: 3x faster than np.power, and exact
            return _fold(lambda trace: np.square(fa(trace)), a)
        case s.BinOp(op=op, left=a, right=b):
            ufunc, fa, fb = _BINARY[op], compile_expr(a), compile_expr(b)
            return _fold(lambda trace: ufunc(fa(trace), fb(trace)), a, b)
        case s.Call(func=func, args=args):
            fns = [compile_expr(a) for a in args]
            if func in _CALLS:
                ufunc, (fa,) = _CALLS[func], fns
                return _fold(lambda trace: ufunc(fa(trace)), *args)
            reduce = np.minimum if func == "min" else np.maximum
            first, rest = fns[0], fns[1:]

            def call(trace: Trace):
                out = first(trace)
                for fn in rest:
                    out = reduce(out, fn(trace))
                return out

            return _fold(call, *args)
    raise TypeError(f"not an STL expression: {expr!r}")


def _fold(fn: ExprFn, *operands: s.Expr) -> ExprFn:
    """Evaluate ``fn`` once now if none of its operands reads a signal."""
    if any(s.signal_names(o) for o in operands):
        return fn
    with np.errstate(all="ignore"):
        value = float(fn(None))  # type: ignore[arg-type]  # constant: the trace is not read
    return lambda trace: value


# ----------------------------------------------------------------------------- formulas


def _predicate_fn(node: s.Predicate) -> FormulaFn:
    fl, fr = compile_expr(node.lhs), compile_expr(node.rhs)
    greater = node.op in (">=", ">")
    names = sorted(s.signal_names(node))

    def predicate(trace: Trace) -> np.ndarray:
        value = np.subtract(fl(trace), fr(trace)) if greater else np.subtract(fr(trace), fl(trace))
        if not isinstance(value, np.ndarray):
            value = np.asarray(value, dtype=np.float64)
        if value.shape != trace.shape:
            value = np.broadcast_to(value, trace.shape)
        if np.isnan(value).any():
            for name in names:  # a NaN input signal, or NaN made by the arithmetic?
                _check_signal_nan(name, trace.arrays[name])
            where = tuple(int(i) for i in np.argwhere(np.isnan(value))[0])
            raise STLError(
                f"predicate {s.to_text(node)} is NaN at index {where} (0/0, inf - inf or the "
                "square root of a negative number)"
            )
        return value

    return predicate


@contextmanager
def _sharing(node: s.Node):
    """While the outermost formula compiles, its repeated sub-expressions are known."""
    token = _SHARED.set(repeated_subexpressions(node)) if _SHARED.get() is None else None
    try:
        yield
    finally:
        if token is not None:
            _SHARED.reset(token)


def compile_formula(node: s.Node) -> FormulaFn:
    """A function of the trace returning the robustness signal, shape ``trace.shape``."""
    with _sharing(node):
        return _compile_formula(node)


def _compile_formula(node: s.Node) -> FormulaFn:
    match node:
        case s.Predicate():
            return _predicate_fn(node)
        case s.BoolConst(value=v):
            return lambda trace: np.full(trace.shape, INF if v else -INF)
        case s.Not(operand=f):
            fn = compile_formula(f)
            return lambda trace: np.negative(fn(trace))
        case s.And(left=a, right=b):
            fa, fb = compile_formula(a), compile_formula(b)
            return lambda trace: np.minimum(fa(trace), fb(trace))
        case s.Or(left=a, right=b):
            fa, fb = compile_formula(a), compile_formula(b)
            return lambda trace: np.maximum(fa(trace), fb(trace))
        case s.Implies(left=a, right=b):
            fa, fb = compile_formula(a), compile_formula(b)
            return lambda trace: np.maximum(np.negative(fa(trace)), fb(trace))
        case s.Always(interval=i, operand=f):
            fn = compile_formula(f)
            return lambda trace: window(fn(trace), i, "min")
        case s.Eventually(interval=i, operand=f):
            fn = compile_formula(f)
            return lambda trace: window(fn(trace), i, "max")
        case s.Until(interval=i, left=a, right=b):
            fa, fb = compile_formula(a), compile_formula(b)
            return lambda trace: until(fa(trace), fb(trace), i)
    raise TypeError(f"not an STL formula node: {node!r}")


def compile_at(node: s.Node) -> AtFn:
    """A function ``(trace, t) -> robustness at time t``, shape ``trace.shape[:-1]``.

    Temporal operators at the top reduce only the window they need instead of computing the
    whole robustness signal (the common case of a reward evaluated at ``t = 0``).
    """
    with _sharing(node):
        return _compile_at(node)


def _compile_at(node: s.Node) -> AtFn:
    match node:
        case s.Not(operand=f):
            fn = compile_at(f)
            return lambda trace, t: np.negative(fn(trace, t))
        case s.And(left=a, right=b):
            fa, fb = compile_at(a), compile_at(b)
            return lambda trace, t: np.minimum(fa(trace, t), fb(trace, t))
        case s.Or(left=a, right=b):
            fa, fb = compile_at(a), compile_at(b)
            return lambda trace, t: np.maximum(fa(trace, t), fb(trace, t))
        case s.Implies(left=a, right=b):
            fa, fb = compile_at(a), compile_at(b)
            return lambda trace, t: np.maximum(np.negative(fa(trace, t)), fb(trace, t))
        case s.Always(interval=i, operand=f):
            fn = compile_formula(f)
            return lambda trace, t: window_at(fn(trace), i, "min", t)
        case s.Eventually(interval=i, operand=f):
            fn = compile_formula(f)
            return lambda trace, t: window_at(fn(trace), i, "max", t)
    full = compile_formula(node)
    return lambda trace, t: full(trace)[..., t]
