"""Sliding-window and until kernels over the last (time) axis, vectorized over the batch.

Conventions as in :mod:`stlmarl.stl.semantics`: windows are cut at the trace end; an empty
window gives the reduction's neutral element (+inf for min, -inf for max).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from . import syntax as s

INF = float("inf")


def _fill(kind: str) -> float:
    return INF if kind == "min" else -INF


#: up to this window width the doubling scheme (log2(width) + 1 array passes) beats scipy's
#: O(n) filters (about 12 passes' worth here, trace by trace); wider windows use scipy.
DOUBLING_MAX_WIDTH = 256


def _doubling(x: np.ndarray, width: int, kind: str) -> np.ndarray:
    """Sliding min/max by doubling: ``m_2k[i] = op(m_k[i], m_k[i+k])``, then two overlapping
    power-of-two windows cover ``width``.

    Each step is one ufunc call over the whole batch seen as one flat array (long SIMD loops, no
    per-trace overhead); the last ``k`` samples of every trace, where the flat shift would read
    the next trace, are then reset (their windows are cut at the trace end). Two buffers
    alternate, so a step allocates nothing.
    """
    ufunc = np.minimum if kind == "min" else np.maximum
    n, k = x.shape[-1], 1
    m = np.ascontiguousarray(x)
    spare = [np.empty(x.shape), np.empty(x.shape)]
    while k < width:
        step = k if 2 * k <= width else width - k  # the last step overlaps two windows of k
        out = spare.pop()
        flat_m, flat_out = m.reshape(-1), out.reshape(-1)
        ufunc(flat_m[:-step], flat_m[step:], out=flat_out[:-step])
        out[..., n - step :] = m[..., n - step :]
        if m is not x:
            spare.append(m)
        m = out
        if step < k:
            break
        k *= 2
    return m


def sliding(x: np.ndarray, width: int, kind: str) -> np.ndarray:
    """``out[..., i] = min/max x[..., i : i+width]`` along the last axis, cut at the trace end."""
    if width <= 1:
        return x
    if width <= DOUBLING_MAX_WIDTH:
        return _doubling(x, min(width, x.shape[-1]), kind)
    filt = minimum_filter1d if kind == "min" else maximum_filter1d
    return filt(x, size=width, axis=-1, mode="constant", cval=_fill(kind), origin=-(width // 2))


def suffix(x: np.ndarray, kind: str) -> np.ndarray:
    """``out[..., i] = min/max x[..., i:]``."""
    ufunc = np.minimum if kind == "min" else np.maximum
    return np.flip(ufunc.accumulate(np.flip(x, -1), axis=-1), -1)


def shift_left(x: np.ndarray, k: int, fill: float) -> np.ndarray:
    """``out[..., t] = x[..., t+k]``, ``fill`` past the end."""
    if k == 0:
        return x
    out = np.full(x.shape, fill)
    if k < x.shape[-1]:
        out[..., : x.shape[-1] - k] = x[..., k:]
    return out


def window(x: np.ndarray, interval: s.Interval, kind: str) -> np.ndarray:
    """``out[..., t]`` = min/max of ``x`` over ``[t+lo, min(t+hi, n-1)]``; empty -> +-inf."""
    n, lo, hi = x.shape[-1], interval.lo, interval.hi
    if lo >= n:
        return np.full(x.shape, _fill(kind))
    reduced = suffix(x, kind) if hi is None or hi - lo + 1 >= n - lo else sliding(x, hi - lo + 1, kind)
    return shift_left(reduced, lo, _fill(kind))


def window_at(x: np.ndarray, interval: s.Interval, kind: str, t: int) -> np.ndarray:
    """``window(x, interval, kind)[..., t]`` without computing the other times."""
    n = x.shape[-1]
    start = t + interval.lo
    stop = n if interval.hi is None else min(t + interval.hi, n - 1) + 1
    if start >= stop:
        return np.full(x.shape[:-1], _fill(kind))
    return (np.minimum if kind == "min" else np.maximum).reduce(x[..., start:stop], axis=-1)


def until_unbounded(phi: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """``phi U[0,inf) psi`` by an associative suffix scan.

    Step ``t`` is the clamp ``f_t(x) = max(psi_t, min(phi_t, x)) = clip(x, psi_t, max(phi_t,
    psi_t))``; the result at ``t`` is ``(f_t o ... o f_{n-1})(-inf)``, the lower bound of the
    composed clamp. Clamps compose into clamps, so a Hillis-Steele scan needs log2(n) steps.
    """
    lo = psi.astype(np.float64, copy=True)
    hi = np.maximum(phi, psi)
    n, d = lo.shape[-1], 1
    while d < n:
        outer_lo, outer_hi = lo[..., : n - d], hi[..., : n - d]
        new_lo = np.minimum(np.maximum(lo[..., d:], outer_lo), outer_hi)
        new_hi = np.minimum(np.maximum(hi[..., d:], outer_lo), outer_hi)
        lo[..., : n - d] = new_lo
        hi[..., : n - d] = new_hi
        d *= 2
    return lo


def until(phi: np.ndarray, psi: np.ndarray, interval: s.Interval) -> np.ndarray:
    """``phi U[lo,hi] psi`` over the whole trace (see the module docstring)."""
    n, lo, hi = phi.shape[-1], interval.lo, interval.hi
    if hi is None or hi >= n - 1:
        base = until_unbounded(phi, psi)
        if lo == 0:
            return base
        # phi must hold on [t, t+lo) and then phi U[0,inf) psi from t+lo.
        return np.minimum(sliding(phi, lo, "min"), shift_left(base, lo, -INF))
    out = np.full(phi.shape, -INF)
    phi_prefix = np.full(phi.shape, INF)  # min of phi over [t, t+k-1]
    for k in range(hi + 1):
        m = n - k
        if m <= 0:
            break
        if k >= lo:
            candidate = np.minimum(psi[..., k:], phi_prefix[..., :m])
            np.maximum(out[..., :m], candidate, out=out[..., :m])
        np.minimum(phi_prefix[..., :m], phi[..., k:], out=phi_prefix[..., :m])
    return out
