"""A corpus of malformed formulas and bad constants: each rejected, with type and location."""

from __future__ import annotations

import math

import pytest

from stlmarl.stl import STLError, STLSyntaxError, parse

# (text, constants, line, column, message fragment); column is 1-based
SYNTAX_ERRORS = [
    ("", None, 1, 1, "unexpected end of formula"),
    ("x >=", None, 1, 5, "unexpected end of formula"),
    (">= 1", None, 1, 1, "unexpected '>='"),
    ("x", None, 1, 2, "expected"),
    ("x + 1", None, 1, 6, "a comparison"),
    ("x >= 1 and", None, 1, 11, "unexpected end"),
    ("x >= 1 y >= 2", None, 1, 8, "unexpected 'y'"),
    ("(x >= 1", None, 1, 8, "')'"),
    ("x >= 1)", None, 1, 7, "unexpected ')'"),
    ("x == 1", None, 1, 3, "unexpected character '='"),
    ("x >= 1 && y >= 2", None, 1, 9, "unexpected '&'"),
    ("x ?? 1", None, 1, 3, "unexpected character '?'"),
    ("x >= 1 >= 2", None, 1, 8, "unexpected '>='"),
    ("G[0,3 x >= 1", None, 1, 7, "expected ',' or ']'"),
    ("G[0] x >= 1", None, 1, 4, "unexpected ']'"),
    ("G[] x >= 1", None, 1, 3, "unexpected ']'"),
    ("G[3,1] x >= 1", None, 1, 2, "reversed interval [3, 1]"),
    ("F[-1,2] x >= 1", None, 1, 3, "negative"),
    ("G[0,2.5] x >= 1", None, 1, 5, "not an integer"),
    ("G[0.5,2] x >= 1", None, 1, 3, "not an integer"),
    ("G[inf,2] x >= 1", None, 1, 3, "lower bound"),
    ("G[0,T] x >= 1", None, 1, 5, "unknown constant 'T'"),
    ("G[0,T] x >= 1", {"H": 3}, 1, 5, "known constants: H"),
    ("G[0,T] x >= 1", {"T": 2.5}, 1, 5, "not an integer"),
    ("G[0,T] x >= 1", {"T": -3}, 1, 5, "negative"),
    ("G[5,T] x >= 1", {"T": 3}, 1, 2, "reversed interval [5, 3]"),
    ("foo(x) >= 1", None, 1, 1, "unknown function 'foo'"),
    ("abs(x, y) >= 1", None, 1, 1, "abs() takes 1 argument"),
    ("min(x) >= 1", None, 1, 1, "min() takes at least 2"),
    ("x >= 1e999", None, 1, 6, "out of range"),
    ("x >= 1 U", None, 1, 9, "unexpected end"),
    ("x >= 1 U[0,2]", None, 1, 14, "unexpected end"),
    ("always >= 1", None, 1, 8, "unexpected '>='"),
    ("G >= 1", None, 1, 3, "unexpected '>='"),
    ("x >= 1 and\n  y >= 2 or\n  z >= ", None, 3, 8, "unexpected end"),
    ("x >= 1 and\n  G[2,1] y >= 2", None, 2, 4, "reversed interval"),
    ("x >= 1 and\n  foo(y) >= 2", None, 2, 3, "unknown function"),
    ("__import__('os').system('true') >= 0", None, 1, 12, "unexpected character"),
    ("open('/tmp/stlmarl_pwned', 'w') >= 0", None, 1, 6, "unexpected character"),
    ("x.real >= 0", None, 1, 2, "unexpected character '.'"),
    ("x[0] >= 0", None, 1, 2, "unexpected '['"),
    ("lambda: 1 >= 0", None, 1, 7, "unexpected character ':'"),
    ("not", None, 1, 4, "unexpected end"),
    ("true >= 1", None, 1, 6, "unexpected '>='"),
    ("x >= inf", None, 1, 6, "unexpected 'inf'"),
]


@pytest.mark.parametrize(("text", "constants", "line", "column", "fragment"), SYNTAX_ERRORS)
def test_syntax_errors_are_located(text, constants, line, column, fragment):
    with pytest.raises(STLSyntaxError) as info:
        parse(text, constants)
    err = info.value
    assert isinstance(err, STLError)
    assert isinstance(err, ValueError)
    assert (err.line, err.column) == (line, column), str(err)
    assert fragment in str(err)
    # the message shows the offending line and a caret under the column
    shown_line, caret = str(err).splitlines()[-2:]
    assert shown_line.strip() == (text.splitlines() or [""])[line - 1].strip()
    assert caret.index("^") - 2 == column - 1


BAD_CONSTANTS = [
    ({"eps": math.nan}, "must be finite"),
    ({"eps": math.inf}, "must be finite"),
    ({"eps": -math.inf}, "must be finite"),
    ({"eps": "1.0"}, "must be a real number"),
    ({"eps": True}, "must be a real number"),
    ({"eps": None}, "must be a real number"),
    ({"eps": [1.0]}, "must be a real number"),
    ({"not an identifier": 1.0}, "not an identifier"),
    ({"G": 1.0}, "reserved word"),
    ({"until": 1.0}, "reserved word"),
    ({3: 1.0}, "not an identifier"),
]


@pytest.mark.parametrize(("constants", "fragment"), BAD_CONSTANTS)
def test_bad_constants_are_named(constants, fragment):
    with pytest.raises(STLError, match=fragment) as info:
        parse("x >= eps", constants)
    assert not isinstance(info.value, STLSyntaxError)
    assert repr(next(iter(constants))) in str(info.value)


def test_nothing_is_executed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for text in ("open('pwned', 'w') >= 0", "__import__('os').system('touch pwned') >= 0"):
        with pytest.raises(STLSyntaxError):
            parse(text)
    assert not (tmp_path / "pwned").exists()


@pytest.mark.parametrize("text", [None, 3, b"x >= 1"])
def test_non_string_text(text):
    with pytest.raises(STLError, match="must be a string"):
        parse(text)
