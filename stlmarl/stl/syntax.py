"""Syntax tree of STL formulas: structure only, no semantics.

Nodes are immutable dataclasses. Evaluation lives in :mod:`stlmarl.stl.semantics`, the text
front end in :mod:`stlmarl.stl.parser`. ``to_text`` prints a node back in the grammar's own
syntax (fully parenthesized, so that ``parse(to_text(f))`` gives ``f`` back).
"""

from __future__ import annotations

from dataclasses import dataclass

# ----------------------------------------------------------------------------- expressions


@dataclass(frozen=True)
class Number:
    value: float


@dataclass(frozen=True)
class Constant:
    """A named constant, already resolved to its value at parse time."""

    name: str
    value: float


@dataclass(frozen=True)
class Signal:
    name: str


@dataclass(frozen=True)
class Neg:
    operand: Expr


@dataclass(frozen=True)
class BinOp:
    op: str  # one of + - * / **
    left: Expr
    right: Expr


@dataclass(frozen=True)
class Call:
    func: str  # one of FUNCTIONS
    args: tuple[Expr, ...]


Expr = Number | Constant | Signal | Neg | BinOp | Call

#: function name -> (min arity, max arity or None for variadic)
FUNCTIONS: dict[str, tuple[int, int | None]] = {
    "abs": (1, 1),
    "sqrt": (1, 1),
    "min": (2, None),
    "max": (2, None),
}

# ----------------------------------------------------------------------------- formulas


@dataclass(frozen=True)
class Interval:
    """A discrete-time window ``[lo, hi]`` in steps, relative to the evaluation time.

    ``hi is None`` means unbounded: up to the end of the trace.
    """

    lo: int = 0
    hi: int | None = None

    def to_text(self) -> str:
        return f"[{self.lo}, {'inf' if self.hi is None else self.hi}]"


UNBOUNDED = Interval(0, None)


@dataclass(frozen=True)
class Predicate:
    """``lhs op rhs`` with op in ``>= > <= <``; robustness ``lhs - rhs`` or ``rhs - lhs``."""

    lhs: Expr
    op: str
    rhs: Expr


@dataclass(frozen=True)
class BoolConst:
    value: bool


@dataclass(frozen=True)
class Not:
    operand: Node


@dataclass(frozen=True)
class And:
    left: Node
    right: Node


@dataclass(frozen=True)
class Or:
    left: Node
    right: Node


@dataclass(frozen=True)
class Implies:
    left: Node
    right: Node


@dataclass(frozen=True)
class Always:
    interval: Interval
    operand: Node


@dataclass(frozen=True)
class Eventually:
    interval: Interval
    operand: Node


@dataclass(frozen=True)
class Until:
    interval: Interval
    left: Node
    right: Node


Node = Predicate | BoolConst | Not | And | Or | Implies | Always | Eventually | Until

# ----------------------------------------------------------------------------- traversal


def children(node: Node | Expr) -> tuple:
    """The direct sub-nodes (formulas or expressions) of ``node``."""
    match node:
        case Number() | Constant() | Signal() | BoolConst():
            return ()
        case Neg(operand=e) | Not(operand=e) | Always(operand=e) | Eventually(operand=e):
            return (e,)
        case BinOp(left=a, right=b) | And(left=a, right=b) | Or(left=a, right=b):
            return (a, b)
        case Implies(left=a, right=b) | Until(left=a, right=b):
            return (a, b)
        case Predicate(lhs=a, rhs=b):
            return (a, b)
        case Call(args=args):
            return args
    raise TypeError(f"not an STL syntax node: {node!r}")


def walk(node: Node | Expr):
    """Yield ``node`` and all its descendants, depth first."""
    yield node
    for child in children(node):
        yield from walk(child)


def signal_names(node: Node | Expr) -> frozenset[str]:
    return frozenset(n.name for n in walk(node) if isinstance(n, Signal))


def _num(value: float) -> str:
    return repr(float(value)) if value != int(value) or abs(value) >= 1e16 else str(int(value))


def to_text(node: Node | Expr) -> str:
    """Print ``node`` in the grammar's syntax, parenthesized so it parses back unchanged."""
    match node:
        case Number(value=v):
            return _num(v) if v >= 0 else f"(-{_num(-v)})"
        case Constant(name=name):
            return name
        case Signal(name=name):
            return name
        case Neg(operand=e):
            return f"(-{to_text(e)})"
        case BinOp(op=op, left=a, right=b):
            return f"({to_text(a)} {op} {to_text(b)})"
        case Call(func=f, args=args):
            return f"{f}({', '.join(to_text(a) for a in args)})"
        case Predicate(lhs=a, op=op, rhs=b):
            return f"({to_text(a)} {op} {to_text(b)})"
        case BoolConst(value=v):
            return "true" if v else "false"
        case Not(operand=f):
            return f"(not {to_text(f)})"
        case And(left=a, right=b):
            return f"({to_text(a)} and {to_text(b)})"
        case Or(left=a, right=b):
            return f"({to_text(a)} or {to_text(b)})"
        case Implies(left=a, right=b):
            return f"({to_text(a)} -> {to_text(b)})"
        case Always(interval=i, operand=f):
            return f"(always{i.to_text()} {to_text(f)})"
        case Eventually(interval=i, operand=f):
            return f"(eventually{i.to_text()} {to_text(f)})"
        case Until(interval=i, left=a, right=b):
            return f"({to_text(a)} until{i.to_text()} {to_text(b)})"
    raise TypeError(f"not an STL syntax node: {node!r}")
