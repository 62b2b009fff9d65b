"""Property tests of the robustness semantics (hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from stlmarl.stl import Formula, STLError, parse
from stlmarl.stl import syntax as s

from . import reference
from .strategies import arith_expr_min_max, formulas, intervals, simple_predicate, traces

inf_safe = formulas(simple_predicate, constants=True)
arith_predicate = st.builds(s.Predicate, arith_expr_min_max, st.sampled_from([">=", "<="]), arith_expr_min_max)
arithmetic = formulas(arith_predicate | simple_predicate, constants=True, max_leaves=4)


def same(a, b):
    np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=0, atol=1e-9)


def rob(node: s.Node, trace) -> np.ndarray:
    return Formula(node).robustness_signal(trace)


@given(inf_safe, traces(batch=(2,), infinite=True))
def test_matches_naive_reference_with_infinities(node, trace):
    ours = rob(node, trace)
    for b in range(2):
        row = {k: list(v[b]) for k, v in trace.items()}
        same(ours[b], reference.robustness_signal(node, row))


@given(arithmetic, traces(batch=(2,)))
def test_matches_naive_reference_with_arithmetic(node, trace):
    ours = rob(node, trace)
    for b in range(2):
        row = {k: list(v[b]) for k, v in trace.items()}
        same(ours[b], reference.robustness_signal(node, row))


@given(inf_safe, intervals(), traces(batch=(3,), infinite=True))
def test_always_is_dual_of_eventually(phi, interval, trace):
    same(rob(s.Always(interval, phi), trace), -rob(s.Eventually(interval, s.Not(phi)), trace))


@given(inf_safe, inf_safe, traces(batch=(2,), infinite=True))
def test_de_morgan(a, b, trace):
    same(rob(s.Not(s.And(a, b)), trace), rob(s.Or(s.Not(a), s.Not(b)), trace))
    same(rob(s.Not(s.Or(a, b)), trace), rob(s.And(s.Not(a), s.Not(b)), trace))
    same(rob(s.Implies(a, b), trace), rob(s.Or(s.Not(a), b), trace))


@given(formulas(simple_predicate, negation=False), traces(batch=(2,)), st.data())
def test_monotone_in_signals(node, trace, data):
    """With every predicate in positive polarity, raising ``x >= c`` signals cannot lower rho."""
    raised = {}
    for name, value in trace.items():
        delta = np.array(data.draw(st.lists(st.floats(0, 5), min_size=value.size, max_size=value.size)))
        raised[name] = value + delta.reshape(value.shape)
    # raise the signals of >= predicates, lower those of <= predicates
    signs = {}
    for p in s.walk(node):
        if isinstance(p, s.Predicate):
            signs[p.lhs.name] = signs.get(p.lhs.name, set()) | {p.op in (">=", ">")}
    for name, polarity in signs.items():
        if polarity == {False}:
            raised[name] = 2 * trace[name] - raised[name]
        elif polarity == {True, False}:
            raised[name] = trace[name]
    assert np.all(rob(node, raised) >= rob(node, trace) - 1e-9)


@given(inf_safe, st.integers(0, 5), st.integers(0, 5), traces(batch=(2,), infinite=True))
def test_interval_splitting(phi, a, b, trace):
    whole = rob(s.Always(s.Interval(0, a + b), phi), trace)
    split = rob(s.And(s.Always(s.Interval(0, a), phi), s.Always(s.Interval(a, a + b), phi)), trace)
    same(whole, split)
    whole = rob(s.Eventually(s.Interval(0, a + b), phi), trace)
    split = rob(s.Or(s.Eventually(s.Interval(0, a), phi), s.Eventually(s.Interval(a, a + b), phi)), trace)
    same(whole, split)


@given(inf_safe, traces(batch=(2,), infinite=True))
def test_zero_width_windows_are_identity(phi, trace):
    same(rob(s.Eventually(s.Interval(0, 0), phi), trace), rob(phi, trace))
    same(rob(s.Always(s.Interval(0, 0), phi), trace), rob(phi, trace))


@given(inf_safe, inf_safe, traces(batch=(2,), infinite=True))
def test_until_true_is_eventually(phi, psi, trace):
    """``true U[a,b] psi == F[a,b] psi`` and ``phi U[0,0] psi == psi``."""
    for interval in (s.Interval(0, None), s.Interval(1, 3), s.Interval(2, None)):
        same(rob(s.Until(interval, s.BoolConst(True), psi), trace), rob(s.Eventually(interval, psi), trace))
    same(rob(s.Until(s.Interval(0, 0), phi, psi), trace), rob(psi, trace))


@given(inf_safe, traces(batch=(4,), infinite=True))
def test_batch_equals_per_trace(node, trace):
    f = Formula(node)
    batched = f.robustness_signal(trace)
    assert batched.shape == (4, trace["x"].shape[-1])
    for b in range(4):
        same(batched[b], f.robustness_signal({k: v[b] for k, v in trace.items()}))


@given(inf_safe, traces(batch=(2, 3), infinite=True), st.data())
def test_robustness_at_t_is_the_signal_at_t(node, trace, data):
    f = Formula(node)
    full = f.robustness_signal(trace)
    t = data.draw(st.integers(0, full.shape[-1] - 1))
    at = f.robustness(trace, t)
    assert at.shape == (2, 3)
    same(at, full[..., t])


@given(inf_safe, traces(batch=(3,), infinite=True))
def test_broadcasting_of_signals(node, trace):
    """A signal shared by all traces ([T]) or all times ([B, 1]) broadcasts like numpy."""
    f = Formula(node)
    shared = {"x": trace["x"][0], "y": trace["y"], "z": trace["z"][:, :1]}
    used = [shared[n] for n in f.signals] or list(shared.values())
    shape = np.broadcast_shapes(*(np.shape(v) for v in used))
    explicit = {k: np.broadcast_to(shared[k], shape) for k in f.signals} or shared
    result = f.robustness_signal(shared)
    assert result.shape == shape
    same(result, f.robustness_signal(explicit))


@given(arithmetic)
def test_printing_round_trips(node):
    assert parse(s.to_text(node)).node == node


@given(traces(batch=(2,)))
def test_incompatible_shapes_are_rejected(trace):
    with pytest.raises(STLError, match="do not broadcast"):
        parse("x >= y").robustness_signal({"x": trace["x"], "y": np.zeros((3, trace["x"].shape[-1] + 1))})
