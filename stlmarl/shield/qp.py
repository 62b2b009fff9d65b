"""The CBF-QP: the least change of a low-level control that satisfies the linearized CBF condition.

    min_u ||u - u_q||^2   s.t.   h_k + g_k . (u - u_q) >= r_k  for every barrier k,   lo <= u <= hi

solved with OSQP, set up once (fixed sparsity) and warm-started from ``u_q``. Solver statuses are
compared by name (osqp 1.x's numeric codes differ from its docs). A result that is not "solved",
or any non-finite input, gives ``None``: a non-solved result is never used.
"""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

SOLVED = "solved"


class CbfQp:
    """One QP shape (``n_barriers`` constraints on ``m`` controls), reused for every solve."""

    def __init__(self, low: np.ndarray, high: np.ndarray, n_barriers: int):
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        self.m, self.k = len(self.low), int(n_barriers)
        # A = [G; I] stored column by column: each column holds k gradient entries, then a 1
        indptr = np.arange(0, (self.k + 1) * self.m + 1, self.k + 1)
        indices = np.concatenate([np.r_[np.arange(self.k), self.k + j] for j in range(self.m)])
        self._a = sp.csc_matrix((np.ones(len(indices)), indices, indptr), shape=(self.k + self.m, self.m))
        self.solver = osqp.OSQP()
        self.solver.setup(
            P=sp.csc_matrix(2.0 * np.eye(self.m)),
            q=np.zeros(self.m),
            A=self._a,
            l=np.r_[np.zeros(self.k), self.low],
            u=np.r_[np.full(self.k, np.inf), self.high],
            verbose=False,
            warm_starting=True,
            polishing=False,
            eps_abs=1e-7,
            eps_rel=1e-7,
            max_iter=4000,
        )
        self.solves = 0
        self.failures = 0

    def solve(self, u_q: np.ndarray, h: np.ndarray, grad: np.ndarray, required: np.ndarray) -> np.ndarray | None:
        """The corrected control, or None (infeasible, not solved, or non-finite input).

        ``u_q`` [m]: the nominal control; ``h`` [k]: the barriers after a step with ``u_q``;
        ``grad`` [k, m]: their gradient in ``u``; ``required`` [k]: the CBF lower bounds.
        """
        self.solves += 1
        u_q, h, grad, required = (np.asarray(a, dtype=float) for a in (u_q, h, grad, required))
        if not all(np.isfinite(a).all() for a in (u_q, h, grad, required)):
            self.failures += 1
            return None
        data = np.concatenate([np.r_[grad[:, j], 1.0] for j in range(self.m)])
        lower = np.r_[required - h + grad @ u_q, self.low]
        upper = np.r_[np.full(self.k, np.inf), self.high]
        self.solver.update(q=-2.0 * u_q, Ax=data, l=lower, u=upper)
        self.solver.warm_start(x=np.clip(u_q, self.low, self.high))
        result = self.solver.solve(raise_error=False)  # a status to read, not an exception
        if result.info.status != SOLVED or result.x is None or not np.isfinite(result.x).all():
            self.failures += 1
            return None
        return np.clip(result.x, self.low, self.high)
