"""Text -> syntax tree, with the grammar in ``grammar.lark`` (LALR, no ``eval``).

Every rejection is an :class:`STLSyntaxError` (located: line, column, caret excerpt) or, for bad
``constants`` passed in by the caller, an :class:`STLError` naming the constant.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Mapping
from functools import lru_cache
from importlib import resources

from lark import Lark, Token, Transformer, v_args
from lark.exceptions import (
    UnexpectedCharacters,
    UnexpectedEOF,
    UnexpectedInput,
    UnexpectedToken,
    VisitError,
)

from . import syntax as s
from .errors import STLError, STLSyntaxError

RESERVED = frozenset(
    ["always", "G", "eventually", "F", "until", "U", "not", "and", "or", "implies", "true", "false", "inf"]
)
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")

#: how terminals are named in "expected ..." messages
_TERMINAL_NAMES = {
    "LPAR": "'('",
    "RPAR": "')'",
    "LBRACKET": "'['",
    "RSQB": "']'",
    "COMMA": "','",
    "COMPARATOR": "a comparison (>=, >, <=, <)",
    "NUMBER": "a number",
    "NAME": "a signal or constant name",
    "PLUS": "'+'",
    "MINUS": "'-'",
    "MULOP": "'*' or '/'",
    "POW": "'**'",
    "IMPLIES": "'->'",
    "OR": "'or'",
    "AND": "'and'",
    "NOT": "'not'",
    "UNTIL": "'until'",
    "ALWAYS": "'always'",
    "EVENTUALLY": "'eventually'",
    "TRUE": "'true'",
    "FALSE": "'false'",
    "INF": "'inf'",
    "$END": "the end of the formula",
}


@lru_cache(maxsize=1)
def _lark() -> Lark:
    grammar = resources.files(__package__).joinpath("grammar.lark").read_text()
    return Lark(grammar, parser="lalr", lexer="basic", maybe_placeholders=False)


def check_constants(constants: Mapping[str, float] | None) -> dict[str, float]:
    """Validate named constants: identifiers, not reserved words, finite real numbers."""
    if constants is None:
        return {}
    if not isinstance(constants, Mapping):
        raise STLError(f"constants must be a mapping name -> number, got {type(constants).__name__}")
    checked: dict[str, float] = {}
    for name, value in constants.items():
        if not isinstance(name, str) or not _IDENTIFIER.match(name):
            raise STLError(f"constant name {name!r} is not an identifier")
        if name in RESERVED:
            raise STLError(f"constant name {name!r} is a reserved word")
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise STLError(f"constant {name!r} must be a real number, got {value!r}")
        if not math.isfinite(float(value)):
            raise STLError(f"constant {name!r} must be finite, got {value!r}")
        checked[name] = float(value)
    return checked


def _end_position(text: str) -> tuple[int, int]:
    lines = text.split("\n")
    return len(lines), len(lines[-1]) + 1


def _expected(names) -> str:
    shown = sorted({_TERMINAL_NAMES.get(n, n) for n in names})
    return ", ".join(shown[:-1]) + (" or " if len(shown) > 1 else "") + shown[-1] if shown else "nothing"


def _syntax_error(exc: UnexpectedInput, text: str) -> STLSyntaxError:
    if isinstance(exc, UnexpectedCharacters):
        return STLSyntaxError(f"unexpected character {exc.char!r}", text, exc.line, exc.column)
    if isinstance(exc, UnexpectedToken) and exc.token.type != "$END":
        token = exc.token
        return STLSyntaxError(
            f"unexpected {token.value!r}; expected {_expected(exc.expected)}", text, token.line, token.column
        )
    expected = exc.expected if isinstance(exc, (UnexpectedToken, UnexpectedEOF)) else ()
    line, column = _end_position(text)
    return STLSyntaxError(f"unexpected end of formula; expected {_expected(expected)}", text, line, column)


@v_args(inline=True)
class _ToSyntax(Transformer):
    """lark tree -> :mod:`syntax` nodes, resolving constants and checking intervals."""

    def __init__(self, text: str, constants: dict[str, float]):
        super().__init__()
        self.text = text
        self.constants = constants

    def _error(self, message: str, token: Token) -> STLSyntaxError:
        return STLSyntaxError(message, self.text, token.line, token.column)

    # expressions
    def number(self, token: Token) -> s.Number:
        value = float(token)
        if not math.isfinite(value):
            raise self._error(f"number {token.value} is out of range", token)
        return s.Number(value)

    def name(self, token: Token) -> s.Expr:
        if token.value in self.constants:
            return s.Constant(token.value, self.constants[token.value])
        return s.Signal(token.value)

    def neg(self, _minus: Token, operand: s.Expr) -> s.Neg:
        return s.Neg(operand)

    def pos(self, _plus: Token, operand: s.Expr) -> s.Expr:
        return operand

    def binop(self, left: s.Expr, op: Token, right: s.Expr) -> s.BinOp:
        return s.BinOp(op.value, left, right)

    def call(self, func: Token, *args: s.Expr) -> s.Call:
        if func.value not in s.FUNCTIONS:
            known = ", ".join(sorted(s.FUNCTIONS))
            raise self._error(f"unknown function {func.value!r}; known functions: {known}", func)
        low, high = s.FUNCTIONS[func.value]
        if len(args) < low or (high is not None and len(args) > high):
            want = f"{low}" if low == high else f"at least {low}"
            raise self._error(f"{func.value}() takes {want} argument(s), got {len(args)}", func)
        return s.Call(func.value, tuple(args))

    # intervals
    def bound(self, *tokens: Token) -> tuple[Token, float | None]:
        token = tokens[-1]
        if token.type == "INF":
            return tokens[0], None
        if token.type == "NAME":
            if token.value not in self.constants:
                known = ", ".join(sorted(self.constants)) or "none"
                raise self._error(
                    f"unknown constant {token.value!r} in an interval bound; known constants: {known}", token
                )
            value = self.constants[token.value]
        else:
            value = float(token)
        if tokens[0].type == "MINUS":
            value = -value
        if value < 0:
            raise self._error(f"interval bound {_fmt(value)} is negative", tokens[0])
        if value != int(value):
            raise self._error(f"interval bound {_fmt(value)} is not an integer number of steps", tokens[0])
        return tokens[0], value

    def interval(self, bracket: Token, lo: tuple, hi: tuple) -> s.Interval:
        (lo_token, lo_value), (_, hi_value) = lo, hi
        if lo_value is None:
            raise self._error("the lower bound of an interval cannot be inf", lo_token)
        if hi_value is not None and hi_value < lo_value:
            raise self._error(f"reversed interval [{_fmt(lo_value)}, {_fmt(hi_value)}]", bracket)
        return s.Interval(int(lo_value), None if hi_value is None else int(hi_value))

    # formulas
    def predicate(self, lhs: s.Expr, op: Token, rhs: s.Expr) -> s.Predicate:
        return s.Predicate(lhs, op.value, rhs)

    def true(self, _token: Token) -> s.BoolConst:
        return s.BoolConst(True)

    def false(self, _token: Token) -> s.BoolConst:
        return s.BoolConst(False)

    def not_(self, _op: Token, operand: s.Node) -> s.Not:
        return s.Not(operand)

    def and_(self, left: s.Node, _op: Token, right: s.Node) -> s.And:
        return s.And(left, right)

    def or_(self, left: s.Node, _op: Token, right: s.Node) -> s.Or:
        return s.Or(left, right)

    def implies(self, left: s.Node, _op: Token, right: s.Node) -> s.Implies:
        return s.Implies(left, right)

    def always(self, _op: Token, *rest) -> s.Always:
        return s.Always(*_interval_and_operand(rest))

    def eventually(self, _op: Token, *rest) -> s.Eventually:
        return s.Eventually(*_interval_and_operand(rest))

    def until(self, left: s.Node, _op: Token, *rest) -> s.Until:
        interval, right = _interval_and_operand(rest)
        return s.Until(interval, left, right)


def _interval_and_operand(rest: tuple) -> tuple[s.Interval, s.Node]:
    return (rest[0], rest[1]) if len(rest) == 2 else (s.UNBOUNDED, rest[0])


def _fmt(value: float) -> str:
    return str(int(value)) if value == int(value) else repr(value)


def parse_node(text: str, constants: Mapping[str, float] | None = None) -> s.Node:
    """Parse ``text`` into a syntax tree (see :func:`stlmarl.stl.parse` for the public API)."""
    if not isinstance(text, str):
        raise STLError(f"formula text must be a string, got {type(text).__name__}")
    checked = check_constants(constants)
    try:
        tree = _lark().parse(text)
    except UnexpectedInput as exc:
        raise _syntax_error(exc, text) from None
    try:
        return _ToSyntax(text, checked).transform(tree)
    except VisitError as exc:
        if isinstance(exc.orig_exc, STLError):
            raise exc.orig_exc from None
        raise
