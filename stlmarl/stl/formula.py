"""The public formula object: parsed text plus its compiled robustness evaluators."""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike

from . import semantics, syntax
from .errors import STLError
from .parser import parse_node


class Formula:
    """An STL formula over named signals (semantics: :mod:`stlmarl.stl.semantics`).

    Signals are arrays ``[..., T]`` (time last, any leading batch axes, broadcast together).
    """

    __slots__ = ("_at_fn", "_signal_fn", "nan_check", "node", "signals", "text")

    def __init__(self, node: syntax.Node, text: str | None = None):
        self.node = node
        self.text = syntax.to_text(node) if text is None else text
        #: the names of the signals the formula reads
        self.signals: frozenset[str] = syntax.signal_names(node)
        #: the signals to scan for NaN on input (the rest is caught by the predicates)
        self.nan_check: frozenset[str] = semantics.nan_masking_signals(node)
        self._signal_fn = semantics.compile_formula(node)
        self._at_fn = semantics.compile_at(node)

    def trace(self, signals: Mapping[str, ArrayLike]) -> semantics.Trace:
        """Validate and convert ``signals`` for this formula (raises :class:`STLError`)."""
        return semantics.prepare_trace(signals, self.signals, self.nan_check)

    def robustness_signal(self, signals: Mapping[str, ArrayLike] | semantics.Trace) -> np.ndarray:
        """Robustness at every time step: shape ``[..., T]``, float64."""
        trace = signals.fresh() if isinstance(signals, semantics.Trace) else self.trace(signals)
        with np.errstate(all="ignore"):
            # results are fresh arrays, except read-only broadcasts of constants: copy those
            return np.require(semantics.in_chunks(self._signal_fn, trace, True), np.float64, ["W"])

    def robustness(self, signals: Mapping[str, ArrayLike] | semantics.Trace, t: int = 0) -> np.ndarray:
        """Robustness at time step ``t`` (``0 <= t < T``): shape ``[...]``, float64."""
        trace = signals if isinstance(signals, semantics.Trace) else self.trace(signals)
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)):
            raise STLError(f"time index t must be an integer, got {t!r}")
        if not 0 <= t < trace.length:
            raise STLError(f"time index t={t} is outside the trace (T={trace.length})")
        with np.errstate(all="ignore"):
            return self.evaluate_at(trace, int(t))

    def evaluate_at(self, trace: semantics.Trace, t: int) -> np.ndarray:
        """:meth:`robustness` without its checks, for callers that evaluate many formulas on one
        validated trace (:func:`stlmarl.stl.reward.score`): ``trace`` from :meth:`trace`, ``0 <= t <
        trace.length``, floating-point warnings silenced by the caller (``np.errstate``)."""
        trace = trace.fresh()
        if math.prod(trace.shape[:-1]) * trace.length <= semantics.CHUNK_SAMPLES:
            value = self._at_fn(trace, t)
        else:
            value = semantics.in_chunks(functools.partial(self._at_fn, t=t), trace, False)
        if isinstance(value, np.ndarray) and value.dtype == np.float64 and value.flags.writeable:
            return value
        # fresh arrays, except read-only broadcasts of constants: copy those
        return np.require(value, np.float64, ["W"])

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Formula) and other.node == self.node

    def __hash__(self) -> int:
        return hash(self.node)

    def __str__(self) -> str:
        return syntax.to_text(self.node)

    def __repr__(self) -> str:
        return f"Formula({self.text!r})"


def parse(text: str, constants: Mapping[str, float] | None = None) -> Formula:
    """Parse STL ``text``; names found in ``constants`` are constants, all others signals.

    Raises :class:`STLSyntaxError` (with ``line``/``column``) for malformed text and
    :class:`STLError` for bad constants.
    """
    return Formula(parse_node(text, constants), text)
