"""The shield's barriers as a postfix program that compiled code interprets (no ``eval``).

A barrier is the robustness ``high - low`` of one predicate of the safety spec (``h >= c`` gives
``h - c``; :mod:`.barriers`). :func:`compile_program` turns the predicates' syntax trees into
one postfix program over numbered signal *slots*; :func:`.kernels.run_program` executes it, per
agent, inside numba loops: the look ahead (:func:`.backup.viable`) evaluates it on every step
of a scenario's compiled rollout without coming back to Python.

The arithmetic is the STL engine's (:mod:`stlmarl.stl.semantics`), operation for operation
(``x ** 2`` as ``x * x``, as ``np.square``; ``min``/``max`` propagate NaN, as
``np.minimum``/``np.maximum``): ``tests/shield/test_program.py`` checks the values against each
predicate's ``Formula.robustness``. NaN handling is the shield's: a NaN barrier, or a NaN in a
signal that ``**`` could hide (``Formula.nan_check``), makes all of that agent's barriers
``-inf`` (:meth:`.shield.Shield.barrier_values`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stlmarl.stl import syntax as s

from .barriers import Barrier
from .kernels import ABS, ADD, CONST, DIV, MAX, MIN, MUL, NEG, POW, SIGNAL, SQRT, SQUARE, STORE, SUB

_BINARY = {"+": ADD, "-": SUB, "*": MUL, "/": DIV, "**": POW}
_UNARY = {"abs": ABS, "sqrt": SQRT}


@dataclass(frozen=True)
class BarrierProgram:
    """``code`` ``int64 [L, 2]`` (opcode, operand); ``constants`` ``float64 [C]``; ``nan_slots``
    ``bool [S]`` (signals whose NaN the program could hide); ``slots`` the signal names in slot
    order; ``n_barriers`` ``K``; ``depth`` the most values on the stack."""

    code: np.ndarray
    constants: np.ndarray
    nan_slots: np.ndarray
    slots: tuple[str, ...]
    n_barriers: int
    depth: int

    @property
    def arguments(self) -> tuple:
        """What :func:`.kernels.run_program` and :func:`.kernels.lookahead_ok` take first."""
        return self.code, self.constants, self.nan_slots, self.n_barriers, self.depth


def compile_program(barriers: Sequence[Barrier], slots: Sequence[str]) -> BarrierProgram:
    """The program computing every barrier of ``barriers`` (in order) from signals numbered as
    ``slots``; :class:`KeyError` naming a signal a barrier reads that ``slots`` lacks."""
    index = {name: i for i, name in enumerate(slots)}
    code: list[tuple[int, int]] = []
    constants: list[float] = []
    depth = [0, 0]  # current, most

    def push(op: int, operand: int = 0, change: int = 1) -> None:
        code.append((op, operand))
        depth[0] += change
        depth[1] = max(depth)

    def emit(expr: s.Expr) -> None:
        match expr:
            case s.Number(value=v) | s.Constant(value=v):
                constants.append(float(v))
                push(CONST, len(constants) - 1)
            case s.Signal(name=name):
                if name not in index:
                    raise KeyError(name)
                push(SIGNAL, index[name])
            case s.Neg(operand=e):
                emit(e)
                push(NEG, change=0)
            case s.BinOp(op="**", left=a, right=s.Number(value=2.0)):
                emit(a)
                push(SQUARE, change=0)
            case s.BinOp(op=op, left=a, right=b):
                emit(a)
                emit(b)
                push(_BINARY[op], change=-1)
            case s.Call(func=func, args=(a,)) if func in _UNARY:
                emit(a)
                push(_UNARY[func], change=0)
            case s.Call(func=func, args=args):
                emit(args[0])
                for arg in args[1:]:  # left to right, as semantics reduces them
                    emit(arg)
                    push(MIN if func == "min" else MAX, change=-1)
            case _:
                raise TypeError(f"not an STL expression: {expr!r}")

    nan_check: set[str] = set()
    for k, barrier in enumerate(barriers):
        predicate = barrier.formula.node
        high, low = (predicate.lhs, predicate.rhs) if predicate.op in (">=", ">") else (predicate.rhs, predicate.lhs)
        emit(high)
        emit(low)
        push(SUB, change=-1)
        push(STORE, k, change=-1)
        nan_check |= barrier.formula.nan_check
    nan_slots = np.zeros(len(slots), dtype=np.bool_)
    for name in nan_check:
        nan_slots[index[name]] = True
    return BarrierProgram(
        code=np.array(code, dtype=np.int64).reshape(-1, 2),
        constants=np.array(constants, dtype=np.float64),
        nan_slots=nan_slots,
        slots=tuple(slots),
        n_barriers=len(barriers),
        depth=max(depth[1], 1),
    )
