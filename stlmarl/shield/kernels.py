"""The shield's CBF check as compiled loops (numba).

The check is a few hundred comparisons on small arrays; as numpy it was some sixty calls whose
overhead cost ten times the arithmetic (``bench/shield_overhead.py``). The rules are the ones
:class:`stlmarl.shield.Shield` documents; ``tests/shield`` checks them on hand-built scenes.

Shapes: ``E`` envs, ``N`` agents, ``A`` actions, ``K`` barriers. ``h`` is ``[E, 1 + N*A, N, K]``:
row 0 the barriers now, row ``1 + i*A + a`` the barriers after agent ``i`` takes action ``a``
(the others their worst admissible actions). Barrier values are never NaN (the shield maps NaN
to ``-inf`` before).

The barriers themselves are computed here too: :func:`run_program` interprets the postfix
program that :mod:`.program` compiles from the spec's safety formulas, and :func:`lookahead_ok`
runs it along a scenario's compiled look ahead.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def required_bound(h_now: float, gamma: float) -> float:
    """The least admissible next value of a barrier that is ``h_now`` now (see
    :meth:`stlmarl.shield.Shield.required`)."""
    if h_now == np.inf:
        return 0.0
    if not h_now > -np.inf:  # -inf: a state that cannot be judged
        return np.inf
    return (1.0 - gamma) * h_now if h_now >= 0 else h_now


@njit(cache=True)
def cut_in_bound(h_now: float, required: float, cut_in: float) -> float:
    """The least admissible next value, after a lane change, of a barrier that is ``h_now`` now
    (``required``: its CBF bound). A car moving in front of another is a jump the CBF cannot
    follow: the follower's barrier drops from the distance to its old leader (or +inf, none) to
    the distance to the newcomer, however far away the old leader was. So a lane change may
    leave a barrier at ``cut_in`` (the margin) where the CBF would ask more: ``min(required,
    cut_in)``, and ``cut_in`` where there was no leader. ``cut_in = 0``, or a barrier below 0 or
    unjudgeable (``-inf``: nothing is certified): the plain CBF bound."""
    if h_now == np.inf:
        return cut_in
    if cut_in > 0 and h_now >= 0:
        return min(required, cut_in)
    return required


@njit(cache=True)
def check(h, active, interacting, reference_action, gamma, cut_in, tolerance):
    """The CBF check of every candidate.

    Returns ``required`` ``[E, N, K]``; ``margins`` ``[E, N, A]`` (the least ``h' - required``
    of the agent's own barriers, ``-inf`` if NaN); ``safe`` ``[E, N, A]`` (margin >= -tolerance
    and, for an interacting action, every other active agent ``j``'s barriers at or above
    ``min(required_j, h_j after i's reference action)``); for an interacting action (a lane
    change) every bound, its own and the others', is :func:`cut_in_bound` instead; ``safety``
    ``[E, N, A]`` (the least own barrier after the action: the fallback's ranking);
    ``min_barrier`` ``[E]`` (the least barrier of an active agent now, +inf if none).
    """
    e, _, n, k = h.shape
    a = interacting.size
    required = np.empty((e, n, k))
    margins, safety = np.empty((e, n, a)), np.empty((e, n, a))
    safe = np.zeros((e, n, a), dtype=np.bool_)
    min_barrier = np.full(e, np.inf)
    for env in range(e):
        for i in range(n):
            for b in range(k):
                required[env, i, b] = required_bound(h[env, 0, i, b], gamma)
                if active[env, i]:
                    min_barrier[env] = min(min_barrier[env], h[env, 0, i, b])
        for i in range(n):
            for action in range(a):
                row = 1 + i * a + action
                margin, least = np.inf, np.inf
                for b in range(k):
                    least = min(least, h[env, row, i, b])
                    bound = required[env, i, b]
                    if interacting[action]:
                        bound = cut_in_bound(h[env, 0, i, b], bound, cut_in)
                    gap = h[env, row, i, b] - bound
                    margin = -np.inf if np.isnan(gap) else min(margin, gap)  # -inf stays
                margins[env, i, action], safety[env, i, action] = margin, least
                ok = margin >= -tolerance
                if ok and interacting[action]:
                    reference = 1 + i * a + reference_action
                    for j in range(n):
                        if j == i or not active[env, j]:
                            continue
                        for b in range(k):
                            bound = cut_in_bound(h[env, 0, j, b], required[env, j, b], cut_in)
                            floor = min(bound, h[env, reference, j, b])
                            if not (h[env, row, j, b] >= floor - tolerance or np.isnan(floor)):
                                ok = False
                safe[env, i, action] = ok
    return required, margins, safe, safety, min_barrier


@njit(cache=True)
def finish(safe, active, safety):
    """Masks ``[E, N, A]`` from the safe actions: inactive agents may do anything; an active
    agent with no safe action gets its safest one (largest ``safety``, the first on ties).
    Returns the masks, ``fell_back`` ``[E, N]`` and the actions removed per env ``[E]``."""
    e, n, a = safe.shape
    mask = safe.copy()
    fell_back = np.zeros((e, n), dtype=np.bool_)
    removed = np.zeros(e, dtype=np.int64)
    for env in range(e):
        for i in range(n):
            if not active[env, i]:
                mask[env, i, :] = True
                continue
            allowed = 0
            for action in range(a):
                allowed += mask[env, i, action]
            if allowed == 0:
                mask[env, i, np.argmax(safety[env, i])] = True
                fell_back[env, i] = True
                allowed = 1
            removed[env] += a - allowed
    return mask, fell_back, removed


# ----------------------------------------------------------------- the barriers' postfix program

#: the program's opcodes (:mod:`.program` writes them); the operand column holds a constant's
#: index, a signal's slot or a barrier's index. Defined here, beside their interpreter: numba
#: freezes globals into its cached machine code, and its cache follows this file only.
CONST, SIGNAL, NEG, ADD, SUB, MUL, DIV, POW, SQUARE, ABS, SQRT, MIN, MAX, STORE = range(14)


@njit(cache=True, error_model="numpy")
def run_program(code, constants, nan_slots, signals, out, stack):
    """Every barrier of ``B`` states at once: ``signals`` ``[B, S, N]`` into ``out`` ``[B, N, K]``
    (the opcodes above, written by :mod:`.program`; NaN becomes ``-inf``, for the whole agent where a
    ``nan_slots`` signal is NaN); ``stack``: scratch ``[depth, B, N]`` (or larger). Each opcode
    is dispatched once for all ``B * N`` values (a vectorized interpreter)."""
    rows, n = signals.shape[0], signals.shape[2]
    top = 0
    for line in range(code.shape[0]):
        op, arg = code[line, 0], code[line, 1]
        if op in (CONST, SIGNAL):
            for b in range(rows):
                for i in range(n):
                    stack[top, b, i] = constants[arg] if op == CONST else signals[b, arg, i]
            top += 1
        elif op == STORE:
            top -= 1
            for b in range(rows):
                for i in range(n):
                    value = stack[top, b, i]
                    out[b, i, arg] = -np.inf if np.isnan(value) else value
        elif op in (NEG, SQUARE, ABS, SQRT):  # in place
            for b in range(rows):
                for i in range(n):
                    a = stack[top - 1, b, i]
                    if op == NEG:
                        a = -a
                    elif op == SQUARE:
                        a = a * a
                    elif op == ABS:
                        a = abs(a)
                    else:
                        a = np.sqrt(a)
                    stack[top - 1, b, i] = a
        else:  # binary: the top two into one
            top -= 1
            for b in range(rows):
                for i in range(n):
                    a, c = stack[top - 1, b, i], stack[top, b, i]
                    if op == ADD:
                        value = a + c
                    elif op == SUB:
                        value = a - c
                    elif op == MUL:
                        value = a * c
                    elif op == DIV:
                        value = a / c
                    elif op == POW:
                        value = a**c
                    elif np.isnan(a) or np.isnan(c):  # min, max: NaN wins, as np.minimum's
                        value = np.nan
                    elif op == MIN:  # the second on ties (0.0 and -0.0), as np.minimum
                        value = a if a < c else c
                    else:
                        value = a if a > c else c
                    stack[top - 1, b, i] = value
    for slot in range(nan_slots.size):
        if nan_slots[slot]:
            for b in range(rows):
                for i in range(n):
                    if np.isnan(signals[b, slot, i]):
                        out[b, i, :] = -np.inf


@njit(cache=True)
def program_values(code, constants, nan_slots, n_barriers, depth, signals):
    """``[B, N, K]`` barriers of ``signals`` ``[B, S, N]`` (:func:`run_program`)."""
    out = np.empty((signals.shape[0], signals.shape[2], n_barriers))
    run_program(code, constants, nan_slots, signals, out, np.empty((depth, signals.shape[0], signals.shape[2])))
    return out


@njit(cache=True)
def lookahead_ok(code, constants, nan_slots, n_barriers, depth, signals, steps, h_start, checked, tolerance):
    """``[M]`` bool: along each row's look ahead, no ``checked`` ``[M, N]`` agent's barrier
    falls below 0 (below its last value, where that is negative) at any of its first
    ``steps[m]`` steps. ``signals`` ``[M, T, S, N]``: the signals after step ``t + 1`` in row
    ``t``; ``h_start`` ``[M, N, K]`` the barriers before the first step."""
    m_rows, t_max, _, n = signals.shape
    ok = np.ones(m_rows, dtype=np.bool_)
    h = np.empty((t_max, n, n_barriers))
    stack = np.empty((depth, t_max, n))
    for m in range(m_rows):
        taken = steps[m]
        run_program(code, constants, nan_slots, signals[m, :taken], h[:taken], stack)
        for t in range(taken):
            for i in range(n):
                if not checked[m, i]:
                    continue
                for k in range(n_barriers):
                    before = h_start[m, i, k] if t == 0 else h[t - 1, i, k]
                    floor = 0.0 if before >= 0 else before
                    if h[t, i, k] < floor - tolerance:
                        ok[m] = False
            if not ok[m]:
                break
    return ok
