"""A deliberately naive STL evaluator, written straight from the definitions, for one trace.

Python floats and loops over every time step and window: slow and obviously right. It is the
oracle for operators rtamt lacks (min/max, true/false, [a, inf] windows).
"""

from __future__ import annotations

import math

from stlmarl.stl import syntax as s

INF = math.inf


def expr(e: s.Expr, trace: dict[str, list[float]], t: int) -> float:
    match e:
        case s.Number(value=v) | s.Constant(value=v):
            return v
        case s.Signal(name=name):
            return trace[name][t]
        case s.Neg(operand=a):
            return -expr(a, trace, t)
        case s.BinOp(op=op, left=a, right=b):
            x, y = expr(a, trace, t), expr(b, trace, t)
            if op == "+":
                return x + y
            if op == "-":
                return x - y
            if op == "*":
                return x * y
            if op == "/":
                return x / y
            return x**y
        case s.Call(func=f, args=args):
            values = [expr(a, trace, t) for a in args]
            if f == "abs":
                return abs(values[0])
            if f == "sqrt":
                return math.sqrt(values[0])
            return min(values) if f == "min" else max(values)
    raise TypeError(e)


def window(interval: s.Interval, t: int, n: int) -> range:
    last = n - 1 if interval.hi is None else min(t + interval.hi, n - 1)
    return range(t + interval.lo, last + 1)


def rho(f: s.Node, trace: dict[str, list[float]], t: int, n: int) -> float:
    match f:
        case s.Predicate(lhs=a, op=op, rhs=b):
            x, y = expr(a, trace, t), expr(b, trace, t)
            return x - y if op in (">=", ">") else y - x
        case s.BoolConst(value=v):
            return INF if v else -INF
        case s.Not(operand=a):
            return -rho(a, trace, t, n)
        case s.And(left=a, right=b):
            return min(rho(a, trace, t, n), rho(b, trace, t, n))
        case s.Or(left=a, right=b):
            return max(rho(a, trace, t, n), rho(b, trace, t, n))
        case s.Implies(left=a, right=b):
            return max(-rho(a, trace, t, n), rho(b, trace, t, n))
        case s.Always(interval=i, operand=a):
            return min((rho(a, trace, k, n) for k in window(i, t, n)), default=INF)
        case s.Eventually(interval=i, operand=a):
            return max((rho(a, trace, k, n) for k in window(i, t, n)), default=-INF)
        case s.Until(interval=i, left=a, right=b):
            best = -INF
            for k in window(i, t, n):
                hold = min((rho(a, trace, j, n) for j in range(t, k)), default=INF)
                best = max(best, min(rho(b, trace, k, n), hold))
            return best
    raise TypeError(f)


def robustness_signal(f: s.Node, trace: dict[str, list[float]]) -> list[float]:
    n = len(next(iter(trace.values())))
    return [rho(f, trace, t, n) for t in range(n)]
