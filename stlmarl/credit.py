"""Difference rewards for a spec's task formulas (``credit: difference``; Wolpert & Tumer 2002,
Agogino & Tumer 2008).

Where the spec's agent row ``k`` speaks for a part of the team's job that any agent may do
(Simple Spread II: landmark ``k``, covered by whoever is nearest), an agent's own row hardly
depends on its own actions, and the team's sum depends on everyone's. The difference reward of
the team's task payment ``G = sum_k t_k`` credits agent ``i`` with what it adds::

    D_i = G(z) - G(z_{-i}) = sum_k t_k - sum_k t_k^{-i}

``t_k^{-i}``: what the task formulas would pay row ``k`` had agent ``i`` not been in the scene,
the other agents' trajectories unchanged. Two agents on one landmark each get little (either
covers it without the other); an agent alone on a landmark gets all of its value. Agent ``i`` is
trained on ``r_i - t_i + D_i``: its own reward with its own row's task payment replaced by its
difference reward (its safety formulas and the bias stay its own). A payment ``t`` is what
:class:`stlmarl.metrics.EpisodeScore` pays a row at a step: the ``every_step`` formulas, the
``at_end`` ones at the row's last step and the change of the ``progress`` ones.

Infos convention: agent ``i``'s info holds ``stl_counterfactual``: ``{signal: [n] values}``, the
task formulas' signals of every row ``k`` at this step, computed without agent ``i`` (memory
signals such as ``visited_first`` kept over the counterfactual episode). The counterfactual
window holds ``[n removed, n rows, steps]`` traces.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence

import numpy as np

from stlmarl.stl import Spec, STLError

COUNTERFACTUAL_KEY = "stl_counterfactual"


class DifferenceCredit:
    """The difference rewards of one episode, kept beside its :class:`~stlmarl.metrics.EpisodeScore`."""

    def __init__(self, spec: Spec, agents: Sequence[str]):
        self.task = spec.task_spec
        self.source = spec.name
        n = len(agents)
        #: the counterfactual traces ``[n removed, n rows, steps]`` of the task formulas' signals
        self.window = self.task.window_buffer((n, n))
        self._names = sorted(self.task.signal_names)
        self._values = {name: np.zeros((n, n)) for name in self._names}
        self._potential = np.zeros(n)  # the rows' task potential at their latest step
        self._counterfactual_potential = np.zeros((n, n))

    def push(self, infos: Mapping[str, Mapping], index: Mapping[str, int]) -> None:
        """Record the step's counterfactual signals from the infos of the agents present."""
        values = self._values
        for agent, info in infos.items():
            signals = info.get(COUNTERFACTUAL_KEY)
            if signals is None:
                raise STLError(
                    f"spec {self.source!r} pays difference rewards (credit: difference), and agent {agent!r}'s "
                    f"info has no {COUNTERFACTUAL_KEY!r} (keys: {sorted(info)}); the env must give every agent's "
                    "task signals without it (envs.mpe.simple_spread2 does, for N >= 2)"
                )
            i = index[agent]
            for name in self._names:
                if name not in signals:
                    raise STLError(
                        f"agent {agent!r}'s {COUNTERFACTUAL_KEY} lack {name!r} (the task formulas of spec "
                        f"{self.source!r} read {', '.join(self._names)}); given: {', '.join(sorted(signals))}"
                    )
                row = np.asarray(signals[name], dtype=np.float64)
                if row.shape != values[name][i].shape:
                    raise STLError(
                        f"agent {agent!r}'s {COUNTERFACTUAL_KEY}[{name!r}] has shape {list(row.shape)}, "
                        f"expected one value per agent row: [{len(values[name][i])}]"
                    )
                values[name][i] = row
        self.window.push(values)

    def rewards(
        self,
        present: np.ndarray,
        ending: np.ndarray,
        reward: np.ndarray,
        robustness: Mapping[str, np.ndarray],
        counterfactual: tuple[np.ndarray, Mapping[str, np.ndarray]] | None = None,
    ) -> np.ndarray:
        """``[n]`` training rewards ``r_i - t_i + D_i`` of one step. ``reward``: each agent's own
        reward ``r`` (every formula, with its ``at_end`` and ``progress`` payments), ``robustness``
        the real rows' (``[n]`` per formula), ``present`` / ``ending`` bool ``[n]``; ``counterfactual``:
        this window's score (``self.window.score()``, or batched by :func:`stlmarl.stl.score_windows`)."""
        task = self.task
        own, self._potential = task.payment(task.step_reward(robustness), robustness, present, ending, self._potential)
        cf_reward, cf_robustness = self.window.score() if counterfactual is None else counterfactual
        both = present[:, None] & present[None, :]
        cf_rows, self._counterfactual_potential = task.payment(
            cf_reward, cf_robustness, both, ending[None, :] & both, self._counterfactual_potential
        )
        team = np.where(present, own, 0.0).sum()
        without = np.where(both, cf_rows, 0.0).sum(axis=1)  # [n]: the team's task payment without agent i
        return np.where(present, reward - own + team - without, 0.0)

    def __deepcopy__(self, memo: dict) -> DifferenceCredit:
        """A copy that shares the immutable task spec (the window copies its own buffers)."""
        twin = DifferenceCredit.__new__(DifferenceCredit)
        for key, value in self.__dict__.items():
            setattr(twin, key, value if key == "task" else copy.deepcopy(value, memo))
        return twin
