"""Hypothesis strategies: random STL syntax trees and traces over the signals x, y, z."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from stlmarl.stl import syntax as s

SIGNALS = ("x", "y", "z")

signal = st.sampled_from(SIGNALS).map(s.Signal)
small_number = st.integers(-5, 5).map(float) | st.floats(-5, 5, allow_nan=False).map(lambda v: round(v, 3))
number = small_number.map(lambda v: s.Number(abs(v)))


def intervals(max_lo: int = 4, max_len: int = 6, unbounded_lo: bool = True) -> st.SearchStrategy:
    bounded = st.tuples(st.integers(0, max_lo), st.integers(0, max_len)).map(lambda p: s.Interval(p[0], p[0] + p[1]))
    unbounded = (st.integers(0, max_lo) if unbounded_lo else st.just(0)).map(lambda lo: s.Interval(lo, None))
    return st.one_of(bounded, bounded, unbounded)


#: ``sig op c``: never NaN, even on infinite signal values
simple_predicate = st.builds(s.Predicate, signal, st.sampled_from([">=", ">", "<=", "<"]), number)


def _arith(children: st.SearchStrategy) -> st.SearchStrategy:
    return st.one_of(
        st.builds(s.BinOp, st.sampled_from(["+", "-", "*"]), children, children),
        st.builds(s.Neg, children),
        st.builds(lambda a: s.Call("abs", (a,)), children),
    )


def _arith_with_min_max(children: st.SearchStrategy) -> st.SearchStrategy:
    return _arith(children) | st.builds(
        lambda f, args: s.Call(f, tuple(args)),
        st.sampled_from(["min", "max"]),
        st.lists(children, min_size=2, max_size=3),
    )


#: arithmetic predicates for finite traces (rtamt can express them: no min/max)
arith_expr = st.recursive(signal | number, _arith, max_leaves=4)
arith_expr_min_max = st.recursive(signal | number, _arith_with_min_max, max_leaves=5)


def formulas(
    predicates: st.SearchStrategy,
    *,
    negation: bool = True,
    constants: bool = False,
    unbounded_lo: bool = True,
    max_leaves: int = 6,
) -> st.SearchStrategy:
    """Random formula trees; ``negation=False`` keeps every predicate in positive polarity."""
    base = predicates
    if constants:
        base = base | st.builds(s.BoolConst, st.booleans())

    def extend(children):
        options = [
            st.builds(s.And, children, children),
            st.builds(s.Or, children, children),
            st.builds(s.Always, intervals(unbounded_lo=unbounded_lo), children),
            st.builds(s.Eventually, intervals(unbounded_lo=unbounded_lo), children),
            st.builds(s.Until, intervals(unbounded_lo=unbounded_lo), children, children),
        ]
        if negation:
            options += [st.builds(s.Not, children), st.builds(s.Implies, children, children)]
        return st.one_of(options)

    return st.recursive(base, extend, max_leaves=max_leaves)


def values(infinite: bool) -> st.SearchStrategy:
    finite = st.floats(-10, 10, allow_nan=False).map(lambda v: round(v, 2))
    return st.one_of(finite, finite, finite, st.sampled_from([np.inf, -np.inf])) if infinite else finite


@st.composite
def traces(draw, batch: tuple[int, ...] = (), min_len: int = 1, max_len: int = 10, infinite: bool = False):
    """A dict x, y, z -> array ``[*batch, n]``."""
    n = draw(st.integers(min_len, max_len))
    size = int(np.prod(batch, dtype=int)) * n
    return {
        name: np.array(draw(st.lists(values(infinite), min_size=size, max_size=size)), dtype=float).reshape(*batch, n)
        for name in SIGNALS
    }
