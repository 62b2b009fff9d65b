"""The batched sampler: an env runner that steps its sub-envs as one batch, with no connector
pipeline in the loop (``sampler: "batched"``).

RLlib's :class:`MultiAgentEnvRunner` runs its env-to-module and module-to-env connector
pipelines, the shield connector and a dozen metric calls per sub-env and step; with a compiled
scene that Python costs more than the env. This runner, one RLlib extension point
(``config.env_runners(env_runner_cls=BatchedEnvRunner)``), keeps RLlib's env, module, episodes,
callbacks, metrics, checkpoints and fault tolerance, and replaces the loop of ``_sample``:

1. one forward pass per module over the rows of every sub-env's acting agents
   (``forward_exploration`` or ``forward_inference``, then the module's action distribution, as
   RLlib's ``GetActions`` does: actions, ``action_logp``, ``action_dist_inputs``); for a module
   that offers ``numpy_actor()`` (the MLP :class:`~stlmarl.rllib.mappo.MaskedActorCritic`) with
   RLlib's categorical distribution, the same in numpy (:mod:`.numpy_policy`: about 5x less
   time at these sizes), exploration drawing from the runner's own generator (its stream
   ``(run seed, runner index, evaluation)``) and greedy rows on a near-tie of logits decided in torch;
2. every sub-env steps: as one batch where their envs batch (:class:`~stlmarl.rllib.env.AdapterBatch`
   over :class:`envs.mpe.batched.MPEBatch`: the particle worlds as one array program), else each
   :class:`~stlmarl.rllib.env.ParallelEnvAdapter` itself (no vector-env copies); a sub-env whose
   episode ended is reset at once (RLlib's vector env spends the next step on it; the batch
   starts several together);
3. one batched shield pass over every sub-env's scene
   (:func:`~stlmarl.rllib.shield_connector.env_masks`) gives the observations their
   ``action_mask`` before they enter the episode (an agent's last observation gets all ones, as
   the shield connector writes), and the shield's tallies;
4. the episodes get the step (``add_env_step`` / ``add_env_reset``) and the callbacks run in
   sub-env order, as RLlib calls them (the STL reward callback reads the step's infos from
   :attr:`BatchedEnvRunner.step_infos`, scores the step's windows in one batch and rewrites the
   rewards);
5. the sample counters are logged once per ``sample`` call, not once per sub-env and step.

The episodes are RLlib's own :class:`MultiAgentEpisode`: the learners do not know which sampler
ran. With the same seeds and actions both samplers give the same episodes
(``tests/rllib/test_batched_runner.py``). Modules must be stateless (the MLP
:class:`~stlmarl.rllib.mappo.MaskedActorCritic`); a recurrent one is refused with a pointer to
``sampler="rllib"``.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, defaultdict

import numpy as np
import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.distribution.torch.torch_distribution import TorchCategorical
from ray.rllib.env.env_runner import ENV_STEP_FAILURE, NUM_ENV_STEP_FAILURES_LIFETIME
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode
from ray.rllib.utils.annotations import override
from ray.rllib.utils.metrics import (
    ENV_STEP_TIMER,
    NUM_AGENT_STEPS_SAMPLED,
    NUM_AGENT_STEPS_SAMPLED_LIFETIME,
    NUM_ENV_STEPS_SAMPLED,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_EPISODES,
    NUM_EPISODES_LIFETIME,
    NUM_MODULE_STEPS_SAMPLED,
    NUM_MODULE_STEPS_SAMPLED_LIFETIME,
    RLMODULE_INFERENCE_TIMER,
    WEIGHTS_SEQ_NO,
)

from stlmarl.metrics import SHIELD_KEY, ShieldTally

from .env import OBSERVATION, adapter_batch
from .numpy_policy import NumpyActor, greedy_actions, sample_actions
from .settings import SAMPLERS
from .shield_connector import ACTION_MASK, agent_rows, build_shields, env_masks, shield_settings

logger = logging.getLogger(__name__)

__all__ = ["SAMPLERS", "BatchedEnvRunner"]


class BatchedEnvRunner(MultiAgentEnvRunner):
    """A :class:`MultiAgentEnvRunner` whose ``_sample`` steps every sub-env as one batch (see the
    module doc). Observations, masks and episodes are as with RLlib's runner."""

    def __init__(self, config, **kwargs):
        self._shields: list = []
        self._pending: list[dict[str, dict[str, np.ndarray]]] = []  # per sub-env: obs to act on
        #: per sub-env: the infos of its latest step, as added to its episode (the STL callback
        #: reads them here: :func:`callbacks.stl.latest_infos`)
        self.step_infos: list[dict] = []
        self._numpy_actors: dict[str, NumpyActor] = {}
        super().__init__(config=config, **kwargs)
        # exploration's draws on the numpy path: a stream of its own per (run seed, runner, evaluation)
        seed = (
            None if self.config.seed is None else [self.config.seed, self.worker_index or 0, self.config.in_evaluation]
        )
        self._rng = np.random.default_rng(seed)
        for module_id, module in (self.module or {}).items():
            if module.is_stateful():
                raise ValueError(
                    f"the batched sampler runs stateless modules only; module {module_id!r} is recurrent: "
                    f'train it with sampler="rllib"'
                )

    @override(MultiAgentEnvRunner)
    def make_env(self) -> None:
        """RLlib's env (a vector env of :class:`ParallelEnvAdapter` sub-envs, seeded as
        RLlib seeds them), and the shields of its sub-envs when the training has the shield."""
        super().make_env()
        self._adapters = [env.unwrapped for env in self.env.envs]
        #: the sub-envs as one batch where their envs batch (:func:`.env.adapter_batch`), built
        #: at the first reset (the scenes must exist); None: each sub-env steps itself
        self._batch = None
        self._batch_tried = False
        settings = shield_settings(self.config._env_to_module_connector)
        self._shields = (
            build_shields(settings["spec"], [a.env for a in self._adapters], settings["gamma"]) if settings else []
        )
        self._n_actions = {
            agent: self._adapters[0].get_action_space(agent).n for agent in self._adapters[0].possible_agents
        }
        self._pending = [{} for _ in self._adapters]
        self.step_infos = [{} for _ in self._adapters]

    @override(MultiAgentEnvRunner)
    def _sample(
        self,
        *,
        num_timesteps: int | None = None,
        num_episodes: int | None = None,
        explore: bool,
        random_actions: bool = False,
        force_reset: bool = False,
    ) -> list[MultiAgentEpisode]:
        done_episodes: list[MultiAgentEpisode] = []
        counts = _Counts()
        self._numpy_actors = _numpy_actors(self.module)
        if force_reset or num_episodes is not None or self._needs_initial_reset:
            self._reset_all()
        if num_episodes is not None:
            self._needs_initial_reset = True
        by_agent_steps = self.config.count_steps_by != "env_steps"

        def more() -> bool:
            if num_timesteps is None:
                return counts.episodes < num_episodes
            return (counts.agent_steps if by_agent_steps else counts.env_steps) < num_timesteps

        while more():
            actions, extras = self._act(explore, random_actions, counts)
            started = time.perf_counter()
            results = self._step_envs(actions)
            counts.env_seconds += time.perf_counter() - started
            if results is ENV_STEP_FAILURE:  # the env was rebuilt: start over, as RLlib does
                counts.env_steps = counts.agent_steps = 0
                self._reset_all()
                continue
            counts.vector_steps += 1
            done_episodes.extend(self._record(results, actions, extras, counts))
        self._log_counts(counts)
        self._done_episodes_for_metrics.extend(done_episodes)
        if num_timesteps is None:
            return done_episodes
        ongoing = []
        lookback = self.config.episode_lookback_horizon
        continuations = [episode.cut(len_lookback_buffer=lookback) for episode in self._ongoing_episodes]
        for episode in self._ongoing_episodes:
            if episode.env_t == 0:
                continue
            episode.validate()
            self._ongoing_episodes_for_metrics[episode.id_].append(episode)
            self._prune_zero_len_sa_episodes(episode)
            ongoing.append(episode.to_numpy() if self.episodes_to_numpy else episode)
        self._ongoing_episodes = continuations
        return done_episodes + ongoing

    # -- the loop's parts ------------------------------------------------------------------

    def _reset_all(self) -> None:
        """New episodes in every sub-env (seeded at the first reset, as RLlib seeds them)."""
        self._ongoing_episodes = [None] * self.num_envs
        self._shared_data = {}
        for index in range(self.num_envs):
            self._new_episode(index, self._ongoing_episodes)
        self._ongoing_episodes_for_metrics.clear()
        observations, infos = self._try_env_reset(seed=self._seed if self._needs_initial_reset else None)
        self._needs_initial_reset = False
        if not self._batch_tried:
            self._batch, self._batch_tried = adapter_batch(self._adapters), True
        elif self._batch is not None:
            for index in range(self.num_envs):
                self._batch.loaded(index)
        masks = self._masks(range(self.num_envs))
        for index in range(self.num_envs):
            self._start_episode(index, observations[index], infos[index], masks)
        for index in range(self.num_envs):
            self._make_on_episode_callback("on_episode_start", index, self._ongoing_episodes)

    def _masks(self, indices) -> dict[int, tuple[np.ndarray, np.ndarray]] | None:
        """Sub-env index -> (mask ``bool [N, A]``, fallbacks ``bool [N]``) of its current scene,
        for ``indices``, in one shield pass; None without the shield."""
        if not self._shields:
            return None
        indices = list(indices)
        if not indices:
            return {}
        mask, fell_back = env_masks(
            [self._shields[i] for i in indices],
            [self._adapters[i].env for i in indices],
            scenes=None if self._batch is None else self._batch.scenes(indices),
        )
        return {index: (mask[k], fell_back[k]) for k, index in enumerate(indices)}

    def _with_masks(self, index: int, observations: dict, done: set, masks) -> dict:
        """``observations`` of sub-env ``index`` with the shield's ``action_mask`` (all ones for
        the agents in ``done``), the shield's tally of the live agents added to the episode."""
        if masks is None:
            return observations
        live = [agent for agent in observations if agent not in done and index in masks]
        rows: dict[str, np.ndarray] = {}
        if live:
            mask, fell_back = masks[index]
            rows, removed, fallbacks = agent_rows(mask, fell_back, self._adapters[index].possible_agents, live)
            episode = self._ongoing_episodes[index]
            episode.custom_data.setdefault(SHIELD_KEY, ShieldTally()).add(removed, fallbacks)
        return {
            agent: {**obs, ACTION_MASK: rows[agent] if agent in rows else np.ones(self._n_actions[agent], np.float32)}
            for agent, obs in observations.items()
        }

    def _start_episode(self, index: int, observations: dict, infos: dict, masks) -> None:
        observations = self._with_masks(index, observations, set(), masks)
        self._ongoing_episodes[index].add_env_reset(observations=observations, infos=infos)
        self.step_infos[index] = infos
        self._pending[index] = observations

    def _act(self, explore: bool, random_actions: bool, counts: _Counts) -> tuple[list[dict], list[dict]]:
        """Per sub-env: the actions of its acting agents, and their extra model outputs."""
        actions: list[dict] = [{} for _ in range(self.num_envs)]
        extras: list[dict] = [{} for _ in range(self.num_envs)]
        if random_actions:
            for index, pending in enumerate(self._pending):
                for agent in pending:
                    actions[index][agent] = self._adapters[index].get_action_space(agent).sample()
            return actions, extras
        rows: dict[str, list[tuple[int, str]]] = defaultdict(list)
        for index, pending in enumerate(self._pending):
            episode = self._ongoing_episodes[index]
            for agent in pending:
                rows[episode.module_for(agent)].append((index, agent))
        started = time.perf_counter()
        for module_id, members in rows.items():
            taken, logp, inputs = self._forward(module_id, members, explore)
            for r, (index, agent) in enumerate(members):
                actions[index][agent] = taken[r]
                extras[index][agent] = {
                    Columns.ACTION_DIST_INPUTS: inputs[r],
                    Columns.ACTION_LOGP: logp[r],
                    WEIGHTS_SEQ_NO: self._weights_seq_no,
                }
        counts.inference_seconds += time.perf_counter() - started
        return actions, extras

    def _forward(self, module_id: str, members: list[tuple[int, str]], explore: bool):
        """One forward pass of module ``module_id`` over ``members`` (sub-env, agent) rows:
        actions, their log-probabilities and the distribution inputs (numpy, row order)."""
        actor = self._numpy_actors.get(module_id)
        if actor is None:
            return self._torch_forward(module_id, members, explore)
        pending = [self._pending[index][agent] for index, agent in members]
        mask = np.stack([obs[ACTION_MASK] for obs in pending]) if ACTION_MASK in pending[0] else None
        logits = actor.logits(np.stack([obs[OBSERVATION] for obs in pending]), mask)
        if explore:
            taken, logp = sample_actions(logits, self._rng)
            return taken, logp, logits
        taken, logp, close = greedy_actions(logits)
        if close.any():  # a near-tie: torch's rounding decides, as RLlib's runner would
            rows = np.flatnonzero(close)
            taken[rows] = self._torch_forward(module_id, [members[r] for r in rows], explore)[0]
        return taken, logp, logits

    def _torch_forward(self, module_id: str, members: list[tuple[int, str]], explore: bool):
        """:meth:`_forward` through the module's own ``forward_exploration`` /
        ``forward_inference`` and its action distribution."""
        module = self.module[module_id]
        first = self._pending[members[0][0]][members[0][1]]
        obs = {
            key: torch.from_numpy(np.stack([self._pending[index][agent][key] for index, agent in members]))
            for key in first
        }
        with torch.no_grad():
            if explore:
                out = module.forward_exploration({Columns.OBS: obs})
                dist = module.get_exploration_action_dist_cls().from_logits(out[Columns.ACTION_DIST_INPUTS])
            else:
                out = module.forward_inference({Columns.OBS: obs})
                dist = module.get_inference_action_dist_cls().from_logits(out[Columns.ACTION_DIST_INPUTS])
                dist = dist.to_deterministic()
            taken = dist.sample()
            logp = dist.logp(taken)
        return taken.numpy(), logp.numpy(), out[Columns.ACTION_DIST_INPUTS].numpy()

    def _step_envs(self, actions: list[dict]):
        """Every sub-env's step (each adapter's own ``step``), or ``ENV_STEP_FAILURE`` when one
        failed and the env was rebuilt (``config.restart_failed_sub_environments``), as RLlib's
        ``_try_env_step``."""
        try:
            if self._batch is not None:
                results = self._batch.step(actions)
            else:
                results = [adapter.step(action) for adapter, action in zip(self._adapters, actions, strict=True)]
            self._log_env_steps(metric=self._metrics_num_try_env_step, num_steps=1)
            return results
        except Exception as error:
            self.metrics.log_value(NUM_ENV_STEP_FAILURES_LIFETIME, 1, reduce="lifetime_sum")
            if self.config.restart_failed_sub_environments:
                logger.exception(f"{type(self).__name__}: an env step failed; rebuilding the env: {error}")
                self.make_env()
                return ENV_STEP_FAILURE
            raise RuntimeError(f"{type(self).__name__}: an env step failed") from error

    def _record(self, results, actions, extras, counts: _Counts) -> list[MultiAgentEpisode]:
        """The step into the episodes, callbacks in sub-env order; a sub-env whose episode
        ended is reset at once (after its ``on_episode_end``). Returns the episodes that ended."""
        ended = [bool(terms["__all__"] or truncs["__all__"]) for _, _, terms, truncs, _ in results]
        masks = self._masks(i for i in range(self.num_envs) if not ended[i])
        finished: list[int] = []
        done_episodes: list[MultiAgentEpisode] = []
        for index, (raw, rewards, terms, truncs, infos) in enumerate(results):
            done = {a for a in raw if terms.get(a, False) or truncs.get(a, False)}
            observations = self._with_masks(index, raw, done, masks)
            episode = self._ongoing_episodes[index]
            episode.add_env_step(
                observations=observations,
                actions=actions[index],
                rewards=rewards,
                infos=infos,
                terminateds=terms,
                truncateds=truncs,
                extra_model_outputs=extras[index],
            )
            counts.add(episode, observations)
            self.step_infos[index] = infos
            self._pending[index] = {a: o for a, o in observations.items() if a not in done}
            self._make_on_episode_callback("on_episode_step", index, self._ongoing_episodes)
            if not ended[index]:
                continue
            self._make_on_episode_callback("on_episode_end", index, self._ongoing_episodes)
            self._prune_zero_len_sa_episodes(episode)
            if self.episodes_to_numpy:
                episode.to_numpy()
            done_episodes.append(episode)
            counts.episodes += 1
            finished.append(index)
            self._new_episode(index, self._ongoing_episodes)
        if finished:
            if self._batch is not None:
                fresh = dict(zip(finished, self._batch.reset(finished), strict=True))
            else:
                fresh = {index: self._adapters[index].reset() for index in finished}
            masks = self._masks(finished)
            for index, (observations, infos) in fresh.items():
                self._start_episode(index, observations, infos, masks)
                self._make_on_episode_callback("on_episode_start", index, self._ongoing_episodes)
        return done_episodes

    def _log_counts(self, counts: _Counts) -> None:
        """The sample counters RLlib's runner logs per sub-env and step, summed over the call."""
        metrics = self.metrics
        if counts.env_steps:
            metrics.log_value(NUM_ENV_STEPS_SAMPLED, counts.env_steps, reduce="sum")
            metrics.log_value(
                NUM_ENV_STEPS_SAMPLED_LIFETIME, counts.env_steps, reduce="lifetime_sum", with_throughput=True
            )
            self._log_env_steps(metric=self._metrics_num_env_steps_sampled, num_steps=counts.env_steps)
        if counts.episodes:
            metrics.log_value(NUM_EPISODES, counts.episodes, reduce="sum")
            metrics.log_value(NUM_EPISODES_LIFETIME, counts.episodes, reduce="lifetime_sum")
        for agent, steps in counts.by_agent.items():
            metrics.log_value((NUM_AGENT_STEPS_SAMPLED, str(agent)), steps, reduce="sum")
            metrics.log_value((NUM_AGENT_STEPS_SAMPLED_LIFETIME, str(agent)), steps, reduce="lifetime_sum")
        for module_id, steps in counts.by_module.items():
            metrics.log_value((NUM_MODULE_STEPS_SAMPLED, module_id), steps, reduce="sum")
            metrics.log_value((NUM_MODULE_STEPS_SAMPLED_LIFETIME, module_id), steps, reduce="lifetime_sum")
        if counts.vector_steps:
            metrics.log_value(ENV_STEP_TIMER, counts.env_seconds / counts.vector_steps)
            metrics.log_value(RLMODULE_INFERENCE_TIMER, counts.inference_seconds / counts.vector_steps)


def _numpy_actors(modules) -> dict[str, NumpyActor]:
    """The modules whose inference can run in numpy: those offering ``numpy_actor()`` (not
    None) with RLlib's categorical distribution for both exploration and inference."""
    out = {}
    for module_id, module in (modules or {}).items():
        make = getattr(module, "numpy_actor", None)
        categorical = all(
            cls() is TorchCategorical
            for cls in (module.get_exploration_action_dist_cls, module.get_inference_action_dist_cls)
        )
        actor = make() if make is not None and categorical else None
        if actor is not None:
            out[module_id] = actor
    return out


class _Counts:
    """What one ``sample`` call counted: env and agent steps (per agent and module), ended
    episodes, vector steps and the seconds spent stepping envs and in inference."""

    def __init__(self):
        self.env_steps = self.agent_steps = self.episodes = self.vector_steps = 0
        self.env_seconds = self.inference_seconds = 0.0
        self.by_agent: Counter = Counter()
        self.by_module: Counter = Counter()

    def add(self, episode: MultiAgentEpisode, observations: dict) -> None:
        self.env_steps += 1
        self.agent_steps += len(observations)
        for agent in observations:
            self.by_agent[agent] += 1
            self.by_module[episode.module_for(agent)] += 1
