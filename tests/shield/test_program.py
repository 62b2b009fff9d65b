"""The barriers' postfix program (stlmarl.shield.program) against the STL engine's semantics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.specs import spec_path
from stlmarl.shield import Barrier, extract_barriers
from stlmarl.shield.kernels import lookahead_ok, program_values
from stlmarl.shield.program import compile_program
from stlmarl.stl import Formula, STLError, load_spec, parse
from stlmarl.stl import syntax as s
from tests.stl.strategies import SIGNALS, arith_expr_min_max, traces

#: the engine's arithmetic beyond the strategies' (+ - * neg abs min max): / ** 2 ** 3 sqrt
_extra = st.one_of(
    st.builds(lambda a, b: s.BinOp("/", a, b), arith_expr_min_max, arith_expr_min_max),
    st.builds(lambda a: s.BinOp("**", a, s.Number(2.0)), arith_expr_min_max),
    st.builds(lambda a: s.BinOp("**", a, s.Number(3.0)), arith_expr_min_max),
    st.builds(lambda a: s.Call("sqrt", (s.Call("abs", (a,)),)), arith_expr_min_max),
)
_EXPRESSIONS = arith_expr_min_max | _extra
_BARRIERS = st.lists(
    st.builds(s.Predicate, _EXPRESSIONS, st.sampled_from([">=", ">", "<=", "<"]), _EXPRESSIONS),
    min_size=1,
    max_size=4,
).map(lambda predicates: [Barrier(f"b[{k}]", Formula(p)) for k, p in enumerate(predicates)])


def run(barriers, signals: dict[str, np.ndarray], slots=SIGNALS) -> np.ndarray:
    """``[B, N, K]`` from signals ``[B, N]`` each."""
    program = compile_program(barriers, slots)
    stacked = np.stack([np.asarray(signals[name], dtype=np.float64) for name in slots], axis=-2)
    return program_values(*program.arguments, np.ascontiguousarray(stacked))


@settings(max_examples=200, deadline=None)
@given(barriers=_BARRIERS, trace=traces(batch=(2, 3), min_len=1, max_len=1, infinite=True))
def test_the_program_computes_each_predicates_robustness(barriers, trace):
    """Each barrier is its predicate's robustness, ``Formula.robustness`` at time 0 (the STL
    engine's semantics), on finite and infinite signals; NaN (``inf - inf``) becomes -inf."""
    signals = {name: values[..., 0] for name, values in trace.items()}  # [2, 3]: 2 scenes, 3 agents
    h = run(barriers, signals)
    assert h.shape == (2, 3, len(barriers))
    for k, barrier in enumerate(barriers):
        for index in np.ndindex(2, 3):  # one at a time: the engine refuses a NaN robustness
            needed = {name: trace[name][index] for name in barrier.formula.signals} or {"x": trace["x"][index]}
            try:
                with np.errstate(all="ignore"):
                    expected = float(barrier.formula.robustness(needed, 0))
            except STLError:
                expected = -np.inf
            np.testing.assert_allclose(h[(*index, k)], expected, rtol=1e-12, atol=1e-12)


def test_the_traffic_jam_barriers_are_bit_for_bit_the_formulas():
    barriers = extract_barriers(load_spec(spec_path("traffic_jam")))
    slots = sorted(set().union(*(b.formula.signals for b in barriers)))
    rng = np.random.default_rng(0)
    signals = {name: rng.uniform(0.0, 30.0, size=(5, 3)) for name in slots}
    signals["dist_front"][0, 1] = np.inf  # no leader
    h = run(barriers, signals, slots)
    for k, barrier in enumerate(barriers):
        np.testing.assert_array_equal(h[..., k], barrier.value(signals))


def test_nan_makes_the_agents_barriers_minus_inf_even_where_the_arithmetic_hides_it():
    # x ** 0 is 1 for x = NaN: the signal itself is checked (Formula.nan_check), for the whole agent
    barriers = [Barrier("b[0]", parse("x ** 0 >= 0")), Barrier("b[1]", parse("y >= 1"))]
    signals = {"x": np.array([[np.nan, 2.0]]), "y": np.array([[5.0, 5.0]]), "z": np.zeros((1, 2))}
    h = run(barriers, signals)
    np.testing.assert_array_equal(h[0], [[-np.inf, -np.inf], [1.0, 4.0]])
    barriers = [Barrier("b[0]", parse("min(x, y) >= 0")), Barrier("b[1]", parse("max(y, x) - 1 >= 0"))]
    h = run(barriers, signals)  # NaN wins in min and max, as np.minimum's
    np.testing.assert_array_equal(h[0], [[-np.inf, -np.inf], [2.0, 4.0]])


def test_a_signal_the_slots_lack_is_named():
    with pytest.raises(KeyError, match="gap"):
        compile_program([Barrier("b[0]", parse("gap >= 1"))], ("x", "y"))


def test_the_look_ahead_verdict_reads_only_the_steps_taken_and_the_checked_agents():
    """``lookahead_ok``: a row fails when a checked agent's barrier drops below 0 (below its
    last value where that is negative) within the row's steps; later steps and unchecked
    agents do not count."""
    program = compile_program([Barrier("b[0]", parse("x >= 0"))], ("x",))
    # rows x agents x steps of x: agent 0 fine, agent 1 dips to -1 at step 2 (of 3)
    path = np.array([[1.0, 2.0, 3.0], [1.0, -1.0, 1.0]])  # [N, T]
    signals = np.ascontiguousarray(np.broadcast_to(path.T[None, :, None, :], (4, 3, 1, 2)))  # [M, T, S, N]
    steps = np.array([3, 3, 1, 3])
    checked = np.array([[True, True], [True, False], [True, True], [False, True]])
    h_start = np.ones((4, 2, 1))
    ok = lookahead_ok(*program.arguments, signals, steps, h_start, checked, 1e-9)
    np.testing.assert_array_equal(ok, [False, True, True, False])
    # below 0 already: each step may not be worse than the one before
    worse, level = np.array([-1.5, -1.8]), np.array([-1.5, -1.5])
    signals = np.stack([worse, level])[:, :, None, None]  # [2 rows, 2 steps, 1 signal, 1 agent]
    ok = lookahead_ok(
        *program.arguments, signals, np.array([2, 2]), np.full((2, 1, 1), -2.0), np.ones((2, 1), bool), 1e-9
    )
    np.testing.assert_array_equal(ok, [False, True])
