"""Oracle tests: our robustness equals rtamt's discrete-time offline monitor, exactly.

Random formulas over every operator rtamt has (bounded and unbounded G, F, U, not, and, or,
implies, + - * abs; min/max rewritten for rtamt), on traces often shorter than the formulas'
horizons, with infinite values where the arithmetic stays NaN-free. Traces have at least 2
samples: rtamt 0.4.10 crashes on a one-sample trace (UnboundLocalError in its sampling check);
the naive reference in test_properties covers those. A fresh rtamt specification per
evaluation (rtamt issue #85).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.specs import SPEC_DIR
from stlmarl.stl import load_spec, parse
from stlmarl.stl import syntax as s
from stlmarl.stl.export import rtamt_robustness_signal, to_rtamt

from .strategies import arith_expr_min_max, formulas, simple_predicate, traces

pytest.importorskip("rtamt")

arith_predicate = st.builds(
    s.Predicate, arith_expr_min_max, st.sampled_from([">=", ">", "<=", "<"]), arith_expr_min_max
)
with_infinities = formulas(simple_predicate, unbounded_lo=False)
with_arithmetic = formulas(arith_predicate | simple_predicate, unbounded_lo=False, max_leaves=5)


def check(formula, trace):
    ours = formula.robustness_signal(trace)
    theirs = rtamt_robustness_signal(formula, trace)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9, err_msg=to_rtamt(formula))


@settings(max_examples=300, deadline=None)
@given(with_infinities, traces(min_len=2, max_len=12, infinite=True))
def test_random_formulas_with_infinite_values(node, trace):
    check(parse(s.to_text(node)), trace)


@settings(max_examples=300, deadline=None)
@given(with_arithmetic, traces(min_len=2, max_len=12))
def test_random_formulas_with_arithmetic(node, trace):
    check(parse(s.to_text(node)), trace)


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
    check(parse(text), trace)


SPEC_FORMULAS = [(p.stem, f) for p in sorted(SPEC_DIR.glob("*.yaml")) for f in load_spec(p).formulas]


@pytest.mark.parametrize(("scenario", "entry"), SPEC_FORMULAS, ids=lambda v: getattr(v, "name", v))
@pytest.mark.parametrize("length", [2, 25, 60])
def test_spec_file_formulas(scenario, entry, length):
    rng = np.random.default_rng(length)
    trace = {name: rng.uniform(-5, 30, size=length) for name in entry.formula.signals}
    check(entry.formula, trace)
