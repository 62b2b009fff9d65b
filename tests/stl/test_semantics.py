"""Hand-computed robustness values and the partial-trace convention, one case at a time."""

from __future__ import annotations

import numpy as np
import pytest

from stlmarl.stl import STLError, parse

INF = np.inf
X = {"x": np.array([3.0, 1.0, 4.0, 1.0, 5.0])}


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("x >= 2", [1, -1, 2, -1, 3]),
        ("x > 2", [1, -1, 2, -1, 3]),  # strict == non-strict
        ("x <= 2", [-1, 1, -2, 1, -3]),
        ("2 < x", [1, -1, 2, -1, 3]),
        ("not x >= 2", [-1, 1, -2, 1, -3]),
        ("G[0,1] x >= 2", [-1, -1, -1, -1, 3]),
        ("G[1,2] x >= 2", [-1, -1, -1, 3, INF]),  # window cut at the end; empty -> +inf
        ("F[1,2] x >= 2", [2, 2, 3, 3, -INF]),  # empty -> -inf
        ("G x >= 2", [-1, -1, -1, -1, 3]),  # no interval: to the end of the trace
        ("F[0, inf] x >= 2", [3, 3, 3, 3, 3]),
        ("G[2, inf] x >= 2", [-1, -1, 3, INF, INF]),
        ("F[0,0] x >= 2", [1, -1, 2, -1, 3]),
        ("true", [INF] * 5),
        ("false", [-INF] * 5),
        ("x >= 2 -> x >= 4", [-1, 1, 0, 1, 1]),
    ],
)
def test_hand_computed(text, expected):
    np.testing.assert_array_equal(parse(text).robustness_signal(X), np.array(expected, dtype=float))


def test_until_uses_the_half_open_window():
    """``phi U[a,b] psi`` at t: max over s of min(psi(s), min phi on [t, s))."""
    phi = np.array([5.0, 4.0, -1.0, 2.0])
    psi = np.array([-3.0, 1.0, 6.0, 0.5])
    f = parse("p >= 0 U[0,2] q >= 0")
    # t=0: s=0 -> -3; s=1 -> min(1, 5)=1; s=2 -> min(6, min(5,4))=4  => 4
    # t=1: s=1 -> 1; s=2 -> min(6, 4)=4; s=3 -> min(0.5, min(4,-1))=-1 => 4
    # t=2: s=2 -> 6 ; s=3 -> min(0.5, -1) => 6 ;  t=3: s=3 -> 0.5
    np.testing.assert_array_equal(f.robustness_signal({"p": phi, "q": psi}), [4, 4, 6, 0.5])
    g = parse("p >= 0 U[1,1] q >= 0")  # s = t+1 only: min(psi(t+1), phi(t)); none at the end
    np.testing.assert_array_equal(g.robustness_signal({"p": phi, "q": psi}), [1, 4, -1, -INF])


def test_infinite_signals_follow_min_and_max():
    gap = np.array([[INF, 10.0, INF], [INF, INF, INF]])
    f = parse("G[0,2] (gap - 2 >= 1)")
    np.testing.assert_array_equal(f.robustness({"gap": gap}), [7.0, INF])
    np.testing.assert_array_equal(parse("F (gap <= 3)").robustness({"gap": gap}), [-7.0, -INF])


def test_robustness_at_a_later_time_and_bounds():
    f = parse("G[0,1] x >= 2")
    assert float(f.robustness(X, 4)) == 3.0
    for t in (-1, 5):
        with pytest.raises(STLError, match="outside the trace"):
            f.robustness(X, t)
    with pytest.raises(STLError, match="integer"):
        f.robustness(X, 1.0)


def test_arithmetic_and_functions():
    sig = {"a": np.array([3.0, -4.0]), "b": np.array([4.0, 3.0])}
    np.testing.assert_allclose(parse("sqrt(a**2 + b**2) >= 5").robustness_signal(sig), [0, 0])
    np.testing.assert_allclose(parse("min(a, b, 0) >= -1").robustness_signal(sig), [1, -3])
    np.testing.assert_allclose(parse("max(abs(a), b) <= 4").robustness_signal(sig), [0, 0])
    np.testing.assert_allclose(parse("-a**2 >= -9").robustness_signal(sig), [0, -7])  # -(a**2)
    np.testing.assert_allclose(parse("a / 2 - 1e-3 >= 0").robustness_signal(sig), [1.499, -2.001])
    np.testing.assert_allclose(parse("2 ** 3 ** 2 >= a").robustness_signal(sig), [509, 516])  # right-assoc


def test_precedence():
    p = {"x": np.array([1.0]), "y": np.array([-2.0]), "z": np.array([3.0])}
    # not binds tighter than and, and tighter than or, or tighter than ->
    assert parse("not x >= 0 and y >= 0 or z >= 0").node == parse("((not x >= 0) and y >= 0) or z >= 0").node
    assert parse("x >= 0 -> y >= 0 -> z >= 0").node == parse("x >= 0 -> (y >= 0 -> z >= 0)").node
    assert parse("x >= 0 and y >= 0 U z >= 0").node == parse("x >= 0 and (y >= 0 U z >= 0)").node
    assert parse("G x >= 0 and y >= 0").node == parse("(G x >= 0) and y >= 0").node
    assert parse("x + 2 * y - z >= 0").node == parse("(x + (2 * y)) - z >= 0").node
    assert float(parse("x >= 0 & y >= 0 | z >= 0").robustness(p)) == 3.0


def test_constants_and_aliases():
    c = {"eps": 0.5, "H": 2}
    a = parse("always[0, H] (x >= eps)", c)
    b = parse("G[0,2] x >= 0.5")
    np.testing.assert_array_equal(a.robustness_signal(X), b.robustness_signal(X))
    assert a.signals == {"x"}
    assert parse("eventually[1,2] x>=0 implies ! x <= 1 | x >= 0 & x >= 1").signals == {"x"}
    assert parse("Gx >= Fy").signals == {"Gx", "Fy"}  # keywords only as whole words
    assert parse("x >= 1 # comment\n and y <= 2").signals == {"x", "y"}


def test_missing_signal_names_itself_and_the_known_ones():
    with pytest.raises(STLError, match=r"missing signal\(s\) 'speed'.*given signals: gap, other"):
        parse("speed >= gap").robustness({"gap": [1.0], "other": [2.0]})


def test_nan_signal_is_named():
    with pytest.raises(STLError, match=r"signal 'gap' contains NaN \(first at index \(1, 0\)\)"):
        parse("gap >= 0").robustness({"gap": [[1.0, 2.0], [np.nan, 0.0]]})


@pytest.mark.parametrize("text", ["x / y >= 0", "sqrt(x) >= 0", "x - y >= 0"])
def test_nan_from_arithmetic_is_an_error(text):
    with pytest.raises(STLError, match="is NaN at index"):
        parse(text).robustness_signal({"x": [0.0, -1.0, INF], "y": [0.0, 1.0, INF]})


def test_bad_signal_values():
    with pytest.raises(STLError, match="scalar"):
        parse("x >= 0").robustness({"x": 1.0})
    with pytest.raises(STLError, match="not a numeric array"):
        parse("x >= 0").robustness({"x": ["a", "b"]})
    with pytest.raises(STLError, match="empty"):
        parse("x >= 0").robustness({"x": []})
    with pytest.raises(STLError, match="mapping"):
        parse("x >= 0").robustness([1.0])


def test_formula_without_signals_takes_the_given_shape():
    assert parse("true and 1 >= 0").robustness_signal({"anything": np.zeros((2, 3))}).shape == (2, 3)
    with pytest.raises(STLError, match="reads no signal"):
        parse("true").robustness({})


def test_long_traces_and_big_batches_are_consistent():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(64, 1000)), rng.normal(size=(64, 1000))
    f = parse("(x >= -1) U[3, 40] (y >= 1.5) and G[0,100] F[0,7] x >= 0 and (x >= -2 U y >= 2)")
    batched = f.robustness_signal({"x": x, "y": y})
    for b in (0, 17, 63):
        np.testing.assert_array_equal(batched[b], f.robustness_signal({"x": x[b], "y": y[b]}))


@pytest.mark.parametrize("width", [1, 2, 3, 7, 24, 25, 255, 256, 257, 300, 2000])
@pytest.mark.parametrize("kind", ["min", "max"])
def test_sliding_windows_on_both_sides_of_the_doubling_threshold(width, kind):
    from stlmarl.stl.windows import sliding

    rng = np.random.default_rng(width)
    x = rng.normal(size=(3, 600))
    x[rng.random(x.shape) < 0.05] = INF
    x[rng.random(x.shape) < 0.05] = -INF
    reduce = np.min if kind == "min" else np.max
    expected = np.stack([[reduce(row[i : i + width]) for i in range(x.shape[1])] for row in x])
    np.testing.assert_array_equal(sliding(x, width, kind), expected)


def test_results_are_writeable_arrays_even_for_constant_formulas():
    out = parse("1 >= 0").robustness_signal({"x": np.zeros((2, 3))})
    out[0, 0] = 5.0  # a read-only broadcast would raise here
    assert out.shape == (2, 3)
    assert out[1, 1] == 1.0


def test_big_batches_are_evaluated_in_chunks_with_the_same_result(monkeypatch):
    from stlmarl.stl import semantics

    rng = np.random.default_rng(1)
    signals = {"x": rng.normal(size=(5, 7, 40)), "y": rng.normal(size=(40,))}  # y shared by the batch
    f = parse("(x >= -1) U[2, 9] (y >= 1) and F[0,5] G[0,3] x >= 0")
    whole_signal, whole_at = f.robustness_signal(signals), f.robustness(signals, 3)
    monkeypatch.setattr(semantics, "CHUNK_SAMPLES", 80)  # 2 rows of 40 samples per chunk
    np.testing.assert_array_equal(f.robustness_signal(signals), whole_signal)
    np.testing.assert_array_equal(f.robustness(signals, 3), whole_at)
    signals["x"][4, 6, 39] = np.inf
    signals["x"][4, 6, 38] = -np.inf
    with pytest.raises(STLError, match=r"is NaN at index \(4, 6, 38\)"):
        parse("x + x * 0 >= 0").robustness_signal(signals)


@pytest.mark.parametrize(
    "text",
    ["x >= 0", "G[0,2] (abs(x) - y >= 0)", "F (min(x, y) <= 1)", "x ** 0 >= 0", "1 ** x >= 0", "(y >= 0) U x >= 0"],
)
def test_nan_in_any_used_signal_is_named_whatever_the_arithmetic(text):
    signals = {"x": np.array([[0.0, 1.0, 2.0], [3.0, np.nan, 4.0]]), "y": np.zeros((2, 3))}
    f = parse(text)
    for call in (lambda: f.robustness_signal(signals), lambda: f.robustness(signals, 2)):
        with pytest.raises(STLError, match=r"signal 'x' contains NaN \(first at index \(1, 1\)\)"):
            call()


def test_repeated_subexpressions_are_shared_within_one_evaluation_only():
    from stlmarl.stl.semantics import repeated_subexpressions

    f = parse("G (x**2 - y >= 0 and x**2 - z >= 1 and x**2 + y**2 <= 100)")
    shared = repeated_subexpressions(f.node)
    assert len(shared) == 1  # x**2 (y**2 occurs once)
    signals = {"x": np.array([[1.0, 5.0]]), "y": np.array([[0.5, 3.0]]), "z": np.array([[0.0, 1.0]])}
    trace = f.trace(signals)
    first = f.robustness(trace)
    trace.arrays["x"][...] = 0.0  # the same Trace, new values: nothing stale is reused
    np.testing.assert_allclose(first, [-0.0])
    np.testing.assert_allclose(f.robustness(trace), [-3.0])
