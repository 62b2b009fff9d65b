"""Oracle tests: our robustness equals rtamt's discrete-time offline monitor, exactly.

The oracle is independent of our parser and exporter: rtamt reads formula text that the tests
make themselves (``rtamt_text``): random syntax trees printed by the test's own printer, once in
our syntax (which our parser reads) and once in rtamt's; written formulas (the paper-like ones,
the spec files') respelled textually for rtamt. So a wrong precedence, a swapped operator or a
wrong interval in our parser shows up here.

Random formulas over every operator rtamt has (bounded and unbounded G, F, U, not, and, or,
implies, + - * abs; min/max respelled for rtamt), on traces often shorter than the formulas'
horizons, with infinite values where the arithmetic stays NaN-free. Traces have at least 2
samples: rtamt 0.4.10 crashes on a one-sample trace (UnboundLocalError in its sampling check);
the naive reference in test_properties covers those.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.specs import SPEC_DIR
from stlmarl.stl import load_spec, parse
from stlmarl.stl import syntax as s
from stlmarl.stl.export import rtamt_robustness_signal

from .rtamt_text import print_formula, rtamt_signal, rtamt_syntax
from .strategies import arith_expr_min_max, formulas, simple_predicate, traces

pytest.importorskip("rtamt")

arith_predicate = st.builds(
    s.Predicate, arith_expr_min_max, st.sampled_from([">=", ">", "<=", "<"]), arith_expr_min_max
)
with_infinities = formulas(simple_predicate, unbounded_lo=False)
with_arithmetic = formulas(arith_predicate | simple_predicate, unbounded_lo=False, max_leaves=5)


def check_text(ours_text: str, rtamt_text: str, trace, constants=None) -> None:
    """Our parser on ``ours_text`` against rtamt on ``rtamt_text``, over the same trace."""
    ours = parse(ours_text, constants or {}).robustness_signal(trace)
    theirs = rtamt_signal(rtamt_text, trace)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9, err_msg=f"{ours_text}  |  rtamt: {rtamt_text}")


def check_tree(node, trace) -> None:
    check_text(print_formula(node, "ours"), print_formula(node, "rtamt"), trace)


@settings(max_examples=300, deadline=None)
@given(with_infinities, traces(min_len=2, max_len=12, infinite=True))
def test_random_formulas_with_infinite_values(node, trace):
    check_tree(node, trace)


@settings(max_examples=300, deadline=None)
@given(with_arithmetic, traces(min_len=2, max_len=12))
def test_random_formulas_with_arithmetic(node, trace):
    check_tree(node, trace)


@settings(max_examples=100, deadline=None)
@given(with_arithmetic, traces(min_len=2, max_len=12))
def test_the_exporter_agrees_with_the_oracle_text(node, trace):
    """The project's own exporter (used by the benches) against the same independent oracle."""
    formula = parse(print_formula(node, "ours"))
    np.testing.assert_allclose(
        rtamt_robustness_signal(formula, trace), rtamt_signal(print_formula(node, "rtamt"), trace), rtol=0, atol=1e-9
    )


PAPER_LIKE = [
    "always[0, 24] (x - (y - z) * (y - z) / (2 * 3.5) >= 1.5)",
    "eventually[0, 24] (abs(x - 100) <= 2)",
    "always[0, 24] (not (abs(x - 50) <= 5) or eventually[0, 3] (y <= 0))",
    "always[0, 24] ((abs(x) <= 5) -> (z < 30))",
    "eventually[0, 24] ((x <= 0.1) and always (y <= 0.1))",
    "(x >= 0) until[2, 6] (y >= 1)",
    "not ((x >= 0) until (y >= 1)) and eventually[3, 9] (z > 0)",
]


@pytest.mark.parametrize("text", PAPER_LIKE)
@pytest.mark.parametrize("length", [2, 5, 25, 60])
def test_paper_like_formulas(text, length):
    rng = np.random.default_rng(length)
    trace = {name: rng.normal(0, 3, size=length) for name in "xyz"}
    check_text(text, rtamt_syntax(text), trace)


SPEC_FORMULAS = [(p.stem, load_spec(p), f) for p in sorted(SPEC_DIR.glob("*.yaml")) for f in load_spec(p).formulas]


@pytest.mark.parametrize(("scenario", "spec", "entry"), SPEC_FORMULAS, ids=lambda v: getattr(v, "name", v))
@pytest.mark.parametrize("length", [2, 25, 60])
def test_spec_file_formulas(scenario, spec, entry, length):
    """The spec file's own text (not our printout of it): constants substituted, respelled."""
    rng = np.random.default_rng(length)
    trace = {name: rng.uniform(-5, 30, size=length) for name in entry.formula.signals}
    source = entry.formula.text  # the text as written in the file
    check_text(source, rtamt_syntax(source, spec.constants), trace, spec.constants)


def test_rtamt_groups_minus_plus_to_the_right():
    """rtamt 0.4.10's reading of ``x - y + z`` (see ``rtamt_text``); ours is the usual one."""
    trace = {"x": np.array([1.0, 2.0]), "y": np.array([5.0, 5.0]), "z": np.array([3.0, 3.0])}
    np.testing.assert_allclose(rtamt_signal("x - y + z >= 0", trace), [-7.0, -6.0])  # x - (y + z)
    np.testing.assert_allclose(parse("x - y + z >= 0").robustness_signal(trace), [-1.0, 0.0])  # (x - y) + z
