"""Episode scores shared by training callbacks and evaluation: STL return, safety, shield counts.

The infos convention (each agent's info dict, at reset and at every step it takes part in):

| key | meaning |
| --- | --- |
| ``stl_signals`` | required: ``{signal name: value}`` at this step |
| ``crashed`` | optional bool: the agent has crashed |
| ``arrived`` | optional bool: the agent reached its destination |
| ``wait`` | optional number: steps the agent has waited so far |
| a flag of ``flags`` | optional bool: a scenario's own metric (MPE's ``visited_first``) |
| ``stl_counterfactual`` | ``credit: difference``: each row's task signals without this agent |
| | (:class:`stlmarl.stl.reward.DifferenceCredit`) |

Agent ``i``'s STL reward at step ``t`` is what its spec pays (:mod:`stlmarl.stl.reward`: the
windowed reward over its signals up to and including ``t``, step 0 being the reset, the ``at_end``
and ``progress`` payments, the team share or the difference credit); this module tallies it. The
STL return counts the agent's own reward. An agent that has left the episode keeps its last values
in the window and gets no further reward.
``step_satisfaction/<formula>`` is the share of rewarded agent-steps whose window has ``rho >= 0``;
of a formula paid ``at_end``, the share of agents' last steps.

With ``record_trace`` (evaluation), ``satisfaction/<formula>`` is the share of agents whose whole
episode satisfies it: ``rho(phi, w, 0) >= 0`` over the agent's full trace from the reset to its
last step (the paper's semantics, not a window); ``task_satisfaction`` / ``safety_satisfaction``
the share that satisfies every task, respectively every safety formula.

With ``horizon`` (the env steps of a whole episode: :func:`episode_horizon`),
``stl_return_horizon`` is each agent's STL return over the whole horizon, summed over the agents,
on which ending early never pays. An agent whose episode ends before the horizon stays in an
absorbing state that goes on paying: one that arrived (or was truncated) its last step's window
reward (its ``every_step`` formulas and the bias) for each step left; one that crashed is paid its
``every_step`` rewards up to the crash, then the spec's lowest per-step reward for each step left,
and its ``at_end`` and ``progress`` formulas at their lowest values (:meth:`EpisodeScore.lowest`:
``-|c_j| B_j``, ``B_j`` the formula's clip, or for an unclipped one the largest ``|rho_j|`` of the
episode's windows, the reset's included). So a crash is worth at most what any crash-free
continuation pays whose robustness stays within those bounds (always, where every formula is
clipped): each of its steps pays at least the lowest per-step reward, its end and its progress at
least their lowest values (``tests/metrics/test_horizon_and_satisfaction.py``).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from stlmarl.stl import Spec, STLError
from stlmarl.stl.reward import DifferenceCredit, SignalWindow, payment, team_mix


@dataclass
class ShieldTally:
    """The shield's interventions over one episode (kept by the RLlib shield connector in
    ``episode.custom_data[SHIELD_KEY]``, or by :meth:`EpisodeScore.record_shield`)."""

    interventions: int = 0  # agent-steps at which the shield removed an action
    fallbacks: int = 0  # agent-steps with no certified action (given the safest)
    removed: int = 0  # actions removed, summed over agent-steps

    def add(self, removed: Mapping[str, int], fallbacks: Mapping[str, bool]) -> None:
        """One shield step: actions removed and the fallback flag, per agent."""
        self.interventions += sum(1 for r in removed.values() if r > 0)
        self.fallbacks += sum(1 for f in fallbacks.values() if f)
        self.removed += sum(removed.values())


SHIELD_KEY = "shield"
#: the namespace of the episode metrics (:meth:`EpisodeScore.summary`) in RLlib's env runner
#: results (``result["env_runners"][EPISODE_METRICS]``): every key reported, none dropped by a
#: list of known names (``stlmarl.rllib.results.flat_metrics``)
EPISODE_METRICS = "stl"


def episode_horizon(env: Any) -> int | None:
    """The env steps of a whole episode of ``env`` (its, or its ``unwrapped``'s, ``horizon``):
    what ``stl_return_horizon`` counts to; None if the env does not say."""
    horizon = getattr(env, "horizon", None)
    if horizon is None:
        horizon = getattr(getattr(env, "unwrapped", None), "horizon", None)
    return None if horizon is None else int(horizon)


class EpisodeScore:
    """The running score of one multi-agent episode: call :meth:`start`, then :meth:`step`.

    ``flags``: the per-agent bools of the infos whose latest values the summary reports as a
    share of agents (a scenario's own metrics: ``envs.scenarios.Scenario.flags``)."""

    def __init__(
        self,
        spec: Spec,
        agents: Sequence[str],
        *,
        record_robustness: bool = False,
        flags: Sequence[str] = (),
        horizon: int | None = None,
        record_trace: bool = False,
    ):
        self.spec = spec
        #: with ``record_robustness``: per rewarded step, each formula's robustness ``[n]`` (NaN for
        #: the agents absent from that step), what :func:`stlmarl.plots.robustness_figure` draws
        self.robustness_history: list[dict[str, np.ndarray]] | None = [] if record_robustness else None
        self.agents = list(agents)
        self._index = {a: i for i, a in enumerate(self.agents)}
        n = len(self.agents)
        self.window = SignalWindow(spec, (n,))
        self._names = sorted(spec.signal_names)
        self._values = {name: np.zeros(n) for name in self._names}
        self.stl_return = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)  # rewarded steps per agent
        self.ended = np.zeros(n, dtype=bool)  # the agent's last step has been scored
        self._ending = np.zeros(n, dtype=bool)  # the pushed step is the agent's last
        self._at_end = frozenset(f.name for f in spec.at_end)  # the formulas paid at_end
        self._potential = np.zeros(n)  # each agent's potential (stlmarl.stl.reward.potential) at its latest step
        self.satisfied = {f.name: np.zeros(n, dtype=np.int64) for f in spec.formulas}
        self.crashed = np.zeros(n, dtype=bool)
        self.arrived = np.zeros(n, dtype=bool)
        self.wait = np.zeros(n)
        self._flag_names = tuple(flags)
        #: each flag of ``flags`` the infos carried: each agent's latest value
        self.flags: dict[str, np.ndarray] = {}
        self.shield = ShieldTally()
        #: with the spec's ``credit: difference``: the counterfactual task payments
        self.credit = DifferenceCredit(spec, self.agents) if spec.credit == "difference" else None
        #: env steps of a whole episode: with it, ``stl_return_horizon`` (see the module doc)
        self.horizon = horizon
        self._every_step_return = np.zeros(n)  # the window rewards alone (every_step formulas, bias)
        self._last_window_reward = np.zeros(n)  # each agent's at its latest step
        #: the largest finite |rho| so far of each unclipped formula (its bound in :meth:`lowest`)
        self._rho_bound = {f.name: 0.0 for f in spec.formulas if f.clip == math.inf}
        #: with ``record_trace``: each step's signal values ``[n]`` and the agents present ``[n]``
        self.trace: list[tuple[dict[str, np.ndarray], np.ndarray]] | None = [] if record_trace else None

    def start(self, infos: Mapping[str, Mapping]) -> None:
        """The reset step: every agent's first signals."""
        missing = [a for a in self.agents if a not in infos]
        if missing:
            raise STLError(f"reset infos lack agent(s) {missing}; every agent needs its first stl_signals")
        present = self._push(infos)
        if self.horizon is not None:  # the reset's robustness bounds the lowest payments too
            self._bound_robustness(present, self.window.score()[1])

    def step(self, infos: Mapping[str, Mapping], ended: Collection[str] = ()) -> dict[str, float]:
        """One env step: the STL reward of each agent in ``infos`` (the agents that took part);
        ``ended``: the agents for which this step is their last (terminated or truncated), paid
        the spec's ``at_end`` formulas. The same as :meth:`push`, then :meth:`apply` of
        ``self.window.score()``."""
        return self.apply(self.push(infos, ended), *self.window.score())

    def push(self, infos: Mapping[str, Mapping], ended: Collection[str] = ()) -> np.ndarray:
        """The first half of :meth:`step`: record the step's infos (the window grows by one step)
        and which agents end with it. Returns ``[n]`` bool, the agents present; score the window
        (alone, or batched with other episodes' by :func:`stlmarl.stl.score_windows`) and
        :meth:`apply` the result before the next push."""
        present = self._push(infos)
        self._ending = np.zeros(len(self.agents), dtype=bool)
        for agent in ended:
            if agent not in infos:
                raise STLError(f"agent {agent!r} ends at a step it has no info for; infos: {sorted(infos)}")
            self._ending[self._index[agent]] = True
        return present

    def apply(
        self,
        present: np.ndarray,
        reward: np.ndarray,
        robustness: Mapping[str, np.ndarray],
        counterfactual: tuple[np.ndarray, Mapping[str, np.ndarray]] | None = None,
    ) -> dict[str, float]:
        """The second half of :meth:`step`: count the window's score (``reward`` ``[n]``, each
        formula's robustness ``[n]``) for the ``present`` agents (with the change of the
        ``progress`` formulas), and the ``at_end`` formulas for those the pushed step ends;
        returns their training rewards: each agent's own, mixed with the team's by the spec's
        ``team_share``, or with ``credit: difference`` its difference reward
        (:meth:`stlmarl.stl.reward.DifferenceCredit.rewards`; ``counterfactual``: the score of
        ``self.credit.window`` if already computed)."""
        ending = present & self._ending
        if self.horizon is not None:
            self._account_horizon(present, reward, robustness)
        reward, self._potential = payment(
            self.spec, reward, robustness, present=present, ending=ending, previous_potential=self._potential
        )
        self.stl_return += np.where(present, reward, 0.0)
        self.steps += present
        self.ended |= ending
        for name, rho in robustness.items():
            self.satisfied[name] += (ending if name in self._at_end else present) & (rho >= 0)
        if self.robustness_history is not None:
            self.robustness_history.append({k: np.where(present, v, np.nan) for k, v in robustness.items()})
        if self.credit is not None:
            training = self.credit.rewards(present, ending, reward, robustness, counterfactual)
        else:
            training = team_mix(self.spec, reward, present)
        values = training.tolist()
        return {agent: values[i] for i, agent in enumerate(self.agents) if present[i]}

    def _account_horizon(self, present: np.ndarray, reward: np.ndarray, robustness: Mapping[str, np.ndarray]) -> None:
        self._every_step_return += np.where(present, reward, 0.0)
        self._last_window_reward = np.where(present, reward, self._last_window_reward)
        self._bound_robustness(present, robustness)

    def _bound_robustness(self, present: np.ndarray, robustness: Mapping[str, np.ndarray]) -> None:
        for name in self._rho_bound:
            size = np.abs(robustness[name][present])
            size = size[np.isfinite(size)]
            if size.size:
                self._rho_bound[name] = max(self._rho_bound[name], float(size.max()))

    def lowest(self) -> tuple[float, float, float]:
        """The spec's lowest payments: per step (the bias and ``-|c_j| B_j`` over the formulas
        paid ``every_step``), at an agent's end (over those paid ``at_end``) and of its final
        potential (over those paid ``progress``); ``B_j`` is the formula's clip, or for an
        unclipped one the largest finite ``|rho_j|`` of the episode so far."""

        def floor(formulas) -> float:
            return -sum(abs(f.weight) * (f.clip if f.clip != math.inf else self._rho_bound[f.name]) for f in formulas)

        return self.spec.bias + floor(self.spec.every_step), floor(self.spec.at_end), floor(self.spec.progress)

    def horizon_returns(self) -> np.ndarray:
        """``[n]`` each agent's STL return over the whole horizon (the module doc's rule)."""
        if self.horizon is None:
            raise STLError("horizon_returns needs the episode's horizon (EpisodeScore(horizon=...))")
        per_step, at_end, progress = self.lowest()
        left = np.maximum(self.horizon - self.steps, 0)
        crashed = self._every_step_return + left * per_step + at_end + progress
        return np.where(self.crashed, crashed, self.stl_return + left * self._last_window_reward)

    def satisfied_episodes(self) -> dict[str, np.ndarray]:
        """With ``record_trace``: per formula, ``[n]`` bool, whether the agent's whole trace (the
        reset to its last step) satisfies it (robustness at time 0 >= 0)."""
        if not self.trace:
            raise STLError("satisfied_episodes needs the recorded trace (EpisodeScore(record_trace=True))")
        values = {name: np.stack([v[name] for v, _ in self.trace], axis=-1) for name in self._names}
        present = np.stack([p for _, p in self.trace], axis=-1)
        out = {f.name: np.zeros(len(self.agents), dtype=bool) for f in self.spec.formulas}
        for i in range(len(self.agents)):
            if not present[i].any():
                continue
            trace = {name: v[i, present[i]] for name, v in values.items()}
            for f in self.spec.formulas:
                out[f.name][i] = float(f.formula.robustness(trace, 0)) >= 0
        return out

    def record_shield(self, removed: Mapping[str, int], fallbacks: Mapping[str, bool]) -> None:
        """The shield's step: actions removed and fallbacks per agent."""
        self.shield.add(removed, fallbacks)

    def _push(self, infos: Mapping[str, Mapping]) -> np.ndarray:
        """Record the step's infos; returns ``[n]`` bool: the agents present in them."""
        present = np.zeros(len(self.agents), dtype=bool)
        values = self._values
        for agent, info in infos.items():
            i = self._index.get(agent)
            if i is None:
                raise STLError(f"infos for unknown agent {agent!r}; the episode's agents: {self.agents}")
            present[i] = True
            signals = info.get("stl_signals")
            if signals is None:
                raise STLError(f"agent {agent!r}'s info has no 'stl_signals'; keys: {sorted(info)}")
            try:
                for name in self._names:
                    values[name][i] = signals[name]
            except KeyError as exc:
                raise STLError(
                    f"agent {agent!r}'s stl_signals lack {exc.args[0]!r} (spec {self.spec.name!r} reads "
                    f"{', '.join(self._names)}); given: {', '.join(sorted(signals))}"
                ) from None
            if info.get("crashed"):
                self.crashed[i] = True
            if info.get("arrived"):
                self.arrived[i] = True
            if "wait" in info:
                self.wait[i] = info["wait"]
            for flag in self._flag_names:
                if flag in info:
                    self.flags.setdefault(flag, np.zeros(len(self.agents), dtype=bool))[i] = bool(info[flag])
        self.window.push(values)
        if self.trace is not None:
            self.trace.append(({name: v.copy() for name, v in values.items()}, present))
        if self.credit is not None:
            self.credit.push(infos, self._index)
        return present

    def __deepcopy__(self, memo: dict) -> EpisodeScore:
        """A copy that shares the immutable spec (RLlib deep-copies ``custom_data`` per chunk)."""
        twin = EpisodeScore.__new__(EpisodeScore)
        for key, value in self.__dict__.items():
            setattr(twin, key, value if key == "spec" else copy.deepcopy(value, memo))
        return twin

    def __getstate__(self) -> dict[str, Any]:
        """Pickled (shipped with an episode to the learner) without spec and window: the totals
        travel, the compiled formulas do not; such a copy can report but not step."""
        return {**self.__dict__, "spec": None, "window": None, "credit": None}

    def summary(self) -> dict[str, float]:
        """Flat metrics of the episode so far (names without a ``train/`` or ``eval/`` prefix)."""
        out = {
            "stl_return": float(self.stl_return.sum()),
            "safety_rate": float(not self.crashed.any()),  # its mean over episodes is the rate
            "collisions": int(self.crashed.sum()),
            "arrivals": int(self.arrived.sum()),
            "arrival_rate": float(self.arrived.mean()),  # arrivals / agents
            "mean_wait": float(self.wait.mean()),
            "shield/interventions": self.shield.interventions,
            "shield/fallbacks": self.shield.fallbacks,
            "shield/removed": self.shield.removed,
        }
        for flag, values in self.flags.items():  # share of agents, at the episode's end
            out[flag] = float(values.mean())
        for agent, value in zip(self.agents, self.stl_return, strict=True):
            out[f"stl_return/{agent}"] = float(value)
        steps = max(int(self.steps.sum()), 1)
        out["shield/fallback_share"] = self.shield.fallbacks / steps  # of the agent-steps
        ends = max(int(self.ended.sum()), 1)
        for name, count in self.satisfied.items():  # the fraction of rewarded steps (or ends) with rho >= 0
            out[f"step_satisfaction/{name}"] = float(count.sum()) / (ends if name in self._at_end else steps)
        if self.horizon is not None:
            horizon = self.horizon_returns()
            out["stl_return_horizon"] = float(horizon.sum())
            for agent, value in zip(self.agents, horizon, strict=True):
                out[f"stl_return_horizon/{agent}"] = float(value)
        if self.trace:
            satisfied = self.satisfied_episodes()
            for name, agents in satisfied.items():
                out[f"satisfaction/{name}"] = float(agents.mean())
            for role, formulas in (("task", self.spec.task), ("safety", self.spec.safety)):
                every = np.logical_and.reduce(
                    [satisfied[f.name] for f in formulas] or [np.ones(len(self.agents), bool)]
                )
                out[f"{role}_satisfaction"] = float(every.mean())
        return out
