"""The STL safety shield: which discrete actions keep every barrier of the safety spec.

For each agent ``i`` and each of its actions ``a``, the scenario model predicts the next state
(agent ``i`` doing ``a``, every other agent its worst admissible action for ``i``), and the action
is safe when the discrete-time CBF condition holds for each of ``i``'s barriers::

    h(x') - h(x) >= -gamma h(x)      i.e.  h(x') >= (1 - gamma) h(x)

(with ``h(x) = +inf``, e.g. no vehicle ahead, the condition is ``h(x') >= 0``; outside the safe
set, ``h(x) < 0``, it is ``h(x') >= h(x)``: see :meth:`Shield.required`). An
*interacting* action of ``i`` (a lane change) must also leave every other agent ``j``'s barriers
at or above ``min((1 - gamma) h_j(x), h_j`` after ``i``'s reference action``)``: ``i`` may not cut in
where ``j``, braking, could not keep its own condition. A car moving in front of another is a
jump the CBF cannot follow: the follower's barrier drops from the distance to its old leader (or
+inf, none) to the one to the newcomer, however far the old leader was. So with the spec's
``shield.cut_in_margin`` (default 0: the plain CBF) a lane change must leave every barrier, its
own and the others', at ``min((1 - gamma) h, cut_in_margin)`` or more, and at ``cut_in_margin``
where there was no leader (:func:`.kernels.cut_in_bound`). With
``correction`` on, an action that fails by at most ``band`` gets a CBF-QP: the least change of its
low-level control that satisfies the linearized condition; if the corrected control passes the
exact check, the action is allowed with that control (:attr:`Shield.corrections`). The mask never
forbids every action of an agent: if none is certified, the one with the largest minimum barrier
value after the step (normally hardest braking) is allowed, and counted as a ``fallback``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, fields
from typing import Any, Protocol

import numpy as np

from stlmarl.stl import Spec, STLError

from . import backup, kernels
from .barriers import Barrier, extract_barriers
from .program import BarrierProgram, compile_program
from .qp import CbfQp

TOLERANCE = 1e-9


class ScenarioModel(Protocol):
    """What the shield needs of a scenario (``envs.traffic_jam.model.TrafficJamModel``).

    States are the scenario's own snapshot objects; a *batch* of states comes out of ``predict``.
    Controls are vectors of ``len(control_low)`` numbers.
    """

    n_agents: int
    n_actions: int
    control_low: np.ndarray
    control_high: np.ndarray
    #: [A] bool: actions that can hurt *other* agents' barriers beyond what those agents' own
    #: worst-case predictions cover (a lane change cuts in front of a follower)
    interacting_actions: np.ndarray
    #: the action an interacting action is compared with (keep lane and speed)
    reference_action: int

    def signals(self, state: Any, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """The spec's signals (at least ``names``) per agent, ``[..., N]`` (batched states give
        batched signals)."""

    def active_agents(self, state: Any) -> np.ndarray:
        """[N] bool: the agents that still choose actions."""

    def candidate_actions(self, state: Any) -> np.ndarray:
        """[N, A, N] joint actions: row ``(i, a)`` has agent ``i`` doing ``a`` and every other agent
        its worst admissible action for ``i``."""

    def predict(
        self, state: Any, actions: np.ndarray, controls: np.ndarray | None = None, include_current: bool = False
    ) -> Any:
        """The states one step later for joint actions ``[P, N]``; ``controls`` ``[P, N, m]``
        (NaN: none) replace the low-level controls of those agents; ``include_current`` puts the
        current state first (one batch to evaluate instead of two)."""

    def nominal_controls(self, state: Any, actions: np.ndarray) -> np.ndarray:
        """[P, N, m]: the low-level controls the scenario's controllers apply for ``actions``."""

    # Optional, for Shield.mask_batch: ``stack(states)`` -> one state with a leading env axis that
    # ``active_agents``, ``predict`` and ``signals`` accept (``[E, ...]`` results); ValueError if
    # the states cannot share a batch. For the look ahead past one step (:mod:`.backup`):
    # ``maneuvering``, ``maneuvering_agents``, ``select``, ``rollout``, and optionally
    # ``lookahead_signals`` + ``lookahead(states, action, steps)`` -> (signals [M, T, S, N],
    # steps taken [M]): the same look ahead in one compiled call.


@dataclass
class ShieldStats:
    """Counts of one or more shield steps."""

    steps: int = 0
    removed: int = 0  # actions masked out (active agents only)
    fallbacks: int = 0  # agents with no certified action, given their safest one
    qp_solves: int = 0
    qp_infeasible: int = 0  # QPs not solved, or whose corrected control failed the exact check
    corrected: int = 0  # actions allowed only thanks to a QP correction
    min_barrier: float = np.inf  # the least barrier value of an active agent seen (signed)

    def add(self, other: ShieldStats) -> None:
        for f in fields(self):
            if f.name == "min_barrier":
                self.min_barrier = min(self.min_barrier, other.min_barrier)
            else:
                setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class Shield:
    """The shield of one scenario: barriers from ``spec.safety``, predictions from ``model``."""

    def __init__(
        self,
        spec: Spec,
        model: ScenarioModel,
        *,
        gamma: float | None = None,
        correction: bool = False,
        band: float = 0.5,
        fd_step: float = 1e-4,
        qp_margin: float = 0.02,
        qp_iterations: int = 3,
    ):
        self.spec = spec
        self.model = model
        self.barriers: tuple[Barrier, ...] = extract_barriers(spec)
        self._signal_names = sorted(frozenset().union(*(b.formula.signals for b in self.barriers)))
        self._program = compile_program(self.barriers, self._signal_names)  # for barrier_values
        #: the same barriers compiled against the signals the model's compiled look ahead computes,
        #: in its order (``model.lookahead_signals``; :func:`.backup.viable`), or None: the look
        #: ahead goes through ``model.rollout`` and :meth:`barrier_values`
        self.lookahead_program: BarrierProgram | None = None
        lookahead_signals = getattr(model, "lookahead_signals", None)
        if lookahead_signals is not None and set(self._signal_names) <= set(lookahead_signals):
            self.lookahead_program = compile_program(self.barriers, lookahead_signals)
        gamma = spec.shield.get("gamma", 0.5) if gamma is None else gamma
        if not 0 < gamma <= 1:
            raise STLError(f"shield gamma must be in (0, 1], got {gamma!r}")
        self.gamma = float(gamma)
        #: [barrier units] the least value a lane change may leave a barrier at that had no leader
        self.cut_in_margin = float(spec.shield.get("cut_in_margin", 0.0))
        backup, backs_up = spec.shield.get("backup"), getattr(model, "backup", "brake")
        if backup is not None and backup != backs_up:
            raise STLError(
                f"spec {spec.name!r} asks for shield.backup {backup!r}; the scenario's model falls back on "
                f"{backs_up!r}" + ("" if hasattr(model, "backup") else " only")
            )
        self.correction = bool(correction)
        self.band, self.fd_step = float(band), float(fd_step)
        self.qp_margin, self.qp_iterations = float(qp_margin), int(qp_iterations)
        self.qp = CbfQp(model.control_low, model.control_high, len(self.barriers))
        self._interacting = np.ascontiguousarray(model.interacting_actions, dtype=np.bool_)
        self.last = ShieldStats()
        self.total = ShieldStats()
        #: [N, A, m] corrected controls of the last mask (NaN where the controllers drive)
        self.corrections = np.full((model.n_agents, model.n_actions, len(model.control_low)), np.nan)
        #: [N, A] the least CBF margin of each action in the last mask (>= 0: certified)
        self.margins = np.zeros((model.n_agents, model.n_actions))
        #: [N] bool: the agents that got a fallback action in the last mask
        self.fell_back = np.zeros(model.n_agents, dtype=bool)
        #: [N, A] each action's least barrier value after the step, for ranking (the fallback)
        self.safety = np.zeros((model.n_agents, model.n_actions))

    def barrier_values(self, state: Any) -> np.ndarray:
        """``[..., N, K]``: every barrier for every agent; ``-inf`` where it is NaN (a NaN signal,
        or arithmetic such as ``inf - inf``): a state the shield cannot judge counts as the least
        safe. The barriers' compiled program (:mod:`.program`) computes them, in one call for
        every state of a batch."""
        signals = self.model.signals(state, self._signal_names)
        missing = sorted(set(self._signal_names) - set(signals))
        if missing:
            raise STLError(
                f"the scenario model gives no signal {missing[0]!r} for the shield's barriers; "
                f"it gives: {', '.join(sorted(signals))}"
            )
        columns = [np.asarray(signals[name], dtype=np.float64) for name in self._signal_names]
        if len({c.shape for c in columns}) > 1:
            columns = np.broadcast_arrays(*columns)
        stacked = np.stack(columns, axis=-2)  # [..., S, N]
        h = kernels.program_values(*self._program.arguments, stacked.reshape(-1, *stacked.shape[-2:]))
        return h.reshape(*stacked.shape[:-2], *h.shape[-2:])

    def required(self, h_now: np.ndarray) -> np.ndarray:
        """The lower bound on the next barrier values: the CBF condition ``(1 - gamma) h`` where
        ``h >= 0``; ``h`` itself where ``h < 0`` (outside the safe set an action may not make things
        worse; demanding a recovery, as the plain condition does, can ask the impossible of a car
        standing too close, and would starve it into fallbacks); 0 where ``h = +inf`` (nothing
        near); +inf where ``h = -inf`` (a state that cannot be judged: nothing is certified).
        Elementwise (:func:`.kernels.required_bound`; the mask computes it in its own loop)."""
        return np.vectorize(kernels.required_bound, otypes=[np.float64])(h_now, self.gamma)

    def mask(self, state: Any) -> np.ndarray:
        """``bool [N, A]``: the actions each agent may take now. Never all False for a row."""
        model, n, n_actions = self.model, self.model.n_agents, self.model.n_actions
        active = np.asarray(model.active_agents(state), dtype=bool)
        joint = self._joint(state)
        predicted = model.predict(state, joint, include_current=True)
        h = self.barrier_values(predicted)
        required, margins, safe, safety, min_barrier = kernels.check(h[None], active[None], *self._check_args)
        backup.certify(self, state, predicted, h[None], safe, active[None], batched=False)
        stats = self._stats(min_barrier)
        self.corrections = np.full((n, n_actions, len(model.control_low)), np.nan)
        if self.correction:
            before = safe[0].copy()
            self._correct(state, joint, active, required[0], margins[0], safe[0], stats)
            corrected = safe[0] & ~before
            backup.withdraw_unviable_corrections(self, state, joint, corrected, safe[0], active)
            stats.corrected -= int(np.count_nonzero(corrected & ~safe[0]))
        (mask,), (self.fell_back,) = self._finish(safe, active[None], safety, stats)
        self.margins, self.safety = margins[0], safety[0]
        return mask

    def mask_batch(self, states: list[Any], stacked: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """The masks of several envs of one configuration in one pass: ``bool [E, N, A]`` and the
        fallback flags ``bool [E, N]``. The model must stack states (``model.stack``; pass its
        result as ``stacked`` if you have it); CBF-QP corrections are not made here (use
        :meth:`mask` per env for those). Much cheaper per env than :meth:`mask` each: the fixed
        cost of a pass is shared by the batch."""
        model = self.model
        if stacked is None:
            stacked = model.stack(list(states))
        active = np.ascontiguousarray(model.active_agents(stacked), dtype=bool)  # [E, N]
        predicted = model.predict(stacked, self._joint(states[0]), include_current=True)
        h = self.barrier_values(predicted)
        _, _, safe, safety, min_barrier = kernels.check(h, active, *self._check_args)
        backup.certify(self, stacked, predicted, h, safe, active, batched=True)
        return self._finish(safe, active, safety, self._stats(min_barrier))

    def _joint(self, state: Any) -> np.ndarray:
        """[N*A, N]: the candidate joint actions, row ``i*A + a`` agent ``i`` doing ``a``."""
        n = self.model.n_agents
        return np.asarray(self.model.candidate_actions(state)).reshape(n * self.model.n_actions, n)

    @property
    def _check_args(self) -> tuple:
        return self._interacting, int(self.model.reference_action), self.gamma, self.cut_in_margin, TOLERANCE

    @staticmethod
    def _stats(min_barrier: np.ndarray) -> ShieldStats:
        """The counts of a pass over ``len(min_barrier)`` envs (one step each)."""
        return ShieldStats(steps=len(min_barrier), min_barrier=float(min_barrier.min(initial=np.inf)))

    def _finish(self, safe: np.ndarray, active: np.ndarray, safety: np.ndarray, stats: ShieldStats):
        """Masks ``[E, N, A]`` and fallback flags ``[E, N]`` from the safe actions (a fallback
        where none is, :func:`.kernels.finish`); the pass's removed actions and fallbacks counted
        in ``stats``, which becomes :attr:`last` and is added to :attr:`total`."""
        mask, fell_back, removed = kernels.finish(safe, np.ascontiguousarray(active), safety)
        stats.fallbacks += int(np.count_nonzero(fell_back))
        stats.removed = int(removed.sum())
        self.total.add(stats)
        self.last = stats
        return mask, fell_back

    def _correct(self, state, joint, active, required, margins, safe, stats) -> None:  # noqa: PLR0917
        """CBF-QP for the actions that fail by at most ``band``; updates ``safe`` in place.

        Each such action gets up to ``qp_iterations`` QPs, each linearized where the last
        correction landed, until its corrected control passes the exact check. The candidates'
        finite-difference probes are predicted together, one model call per iteration."""
        n_actions = self.model.n_actions
        rows = np.argwhere(active[:, None] & ~safe & (margins >= -self.band))
        if not len(rows):
            return
        agents, actions = rows[:, 0], joint[rows[:, 0] * n_actions + rows[:, 1]]  # [R], [R, N]
        u = self.model.nominal_controls(state, actions)[np.arange(len(rows)), agents]  # [R, m]
        probes = self._barriers_with_controls(state, actions, agents, u)  # [R, 1 + m, K]
        live = np.ones(len(rows), dtype=bool)  # still being corrected
        for _ in range(self.qp_iterations):
            for r in np.flatnonzero(live):
                stats.qp_solves += 1
                solution = self._qp_solve(u[r], probes[r], required[agents[r]])
                if solution is None:
                    live[r] = False
                else:
                    u[r] = solution
            if not live.any():
                break
            probes[live] = self._barriers_with_controls(state, actions[live], agents[live], u[live])
            for r in np.flatnonzero(live):
                (i, a), h = rows[r], probes[r, 0]
                if np.all(h >= required[i] - TOLERANCE):  # the exact check of u itself
                    safe[i, a] = True
                    margins[i, a] = float(np.min(h - required[i]))
                    self.corrections[i, a] = u[r]
                    stats.corrected += 1
                    live[r] = False
        stats.qp_infeasible += int(np.count_nonzero(~safe[rows[:, 0], rows[:, 1]]))

    def _barriers_with_controls(self, state, actions: np.ndarray, agents: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``[R, 1 + m, K]``: agent ``agents[r]``'s barriers after one step of joint action
        ``actions[r]`` with its control fixed to ``u[r]``, then to ``u[r]`` with one control
        moved by the finite-difference step (the probes of the QP's linearization)."""
        r, m, n = len(u), u.shape[1], self.model.n_agents
        controls = u[:, None, :] + np.vstack([np.zeros(m), self.fd_step * np.eye(m)])  # [R, 1 + m, m]
        overrides = np.full((r, 1 + m, n, m), np.nan)
        overrides[np.arange(r), :, agents] = controls
        predicted = self.model.predict(state, np.repeat(actions, 1 + m, axis=0), overrides.reshape(-1, n, m))
        h = self.barrier_values(predicted).reshape(r, 1 + m, n, -1)
        return h[np.arange(r), :, agents]

    def _qp_solve(self, u: np.ndarray, probes: np.ndarray, required: np.ndarray):
        """One CBF-QP around control ``u`` from the barriers at the probes (``h[0]`` at ``u``)."""
        with np.errstate(invalid="ignore"):
            grad = ((probes[1:] - probes[0]) / self.fd_step).T  # [K, m]
        # a barrier at +inf (nothing in that lane) constrains nothing here: the exact check of
        # the corrected control still sees anything that comes into range
        free = ~(np.isfinite(probes[0]) & np.isfinite(grad).all(axis=1) & np.isfinite(required))
        h0 = np.where(free, 1.0, probes[0])
        grad = np.where(free[:, None], 0.0, grad)
        bound = np.where(free, 0.0, required + self.qp_margin)  # aim a little inside: h is not linear
        return self.qp.solve(u, h0, grad, bound)
