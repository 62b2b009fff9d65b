"""Difference rewards (``credit: difference``, :class:`stlmarl.stl.reward.DifferenceCredit`) on
Simple Spread II: against an oracle that removes each agent from recorded episodes by hand, and
on built scenes where the answer is known (a redundant agent earns nothing, one that covers nothing earns nothing)."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
import yaml

from envs.mpe import simple_coordination2, simple_spread2
from envs.specs import spec_path
from stlmarl.metrics import EpisodeScore
from stlmarl.stl import STLError, load_spec
from stlmarl.stl.reward import COUNTERFACTUAL_KEY
from tests.envs.test_mpe import place

AGENT_ROWS = {"nearest_first", "nearest_second"}  # Simple Spread II's agent rows: the agent's own distances


def credited(scenario: str, credit: str, *, landmark_rows_only: bool = False) -> object:
    """The scenario's shipped spec with ``credit`` and no team share; ``landmark_rows_only``:
    without the formulas on the agent rows."""
    data = yaml.safe_load(spec_path(scenario).read_text())
    data.pop("team_share", None)
    spec = load_spec({**data, "credit": credit})
    if landmark_rows_only:
        rows = [f for f in data["formulas"] if not AGENT_ROWS & spec[f["name"]].formula.signals]
        spec = load_spec({**data, "credit": credit, "formulas": rows})
    return spec


DIFFERENCE, OWN = credited("simple_spread2", "difference"), credited("simple_spread2", "own")
LANDMARKS, LANDMARKS_OWN = (credited("simple_spread2", c, landmark_rows_only=True) for c in ("difference", "own"))
EPS_1 = DIFFERENCE.constants["eps_1"]
FAR = 3.0  # an agent's own row without it


def random_episode(seed: int, n: int = 3):
    """A shielded episode of random allowed actions: the reset infos, then per step its infos
    and the agents it ends, and the agents' positions ``[steps + 1, n, 2]`` with the landmarks'."""
    env = simple_spread2.parallel_env(N=n, shield=True)
    rng = np.random.default_rng(seed)
    obs, reset_infos = env.reset(seed=seed)
    world = env.unwrapped.world
    positions = [world.positions()[0]]
    steps = []
    while env.agents:
        actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
        obs, _, terminated, truncated, infos = env.step(actions)
        steps.append((infos, [a for a in infos if terminated[a] or truncated[a]]))
        positions.append(world.positions()[0])
    _, _, first, second = world.positions()
    return env.possible_agents, reset_infos, steps, np.array(positions), first, second


def payments(spec, agents, signals: dict[str, np.ndarray]) -> np.ndarray:
    """``[steps, n]``: what ``spec`` (own credit) pays each row at each step, for row signals
    ``[steps + 1, n]`` (step 0 the reset); every row ends at the last step."""
    score = EpisodeScore(spec, agents)

    def infos(t: int) -> dict:
        return {a: {"stl_signals": {name: v[t, k] for name, v in signals.items()}} for k, a in enumerate(agents)}

    score.start(infos(0))
    last = len(next(iter(signals.values()))) - 1
    rows = [score.step(infos(t), agents if t == last else ()) for t in range(1, last + 1)]
    return np.array([[r[a] for a in agents] for r in rows])


def nearest_without(positions: np.ndarray, landmarks: np.ndarray, removed: int) -> np.ndarray:
    """``[steps + 1, n]``: each landmark's distance to the nearest agent other than ``removed``."""
    steps, n = positions.shape[:2]
    out = np.full((steps, len(landmarks)), np.inf)
    for t in range(steps):
        for k, landmark in enumerate(landmarks):
            for j in range(n):
                if j != removed:
                    out[t, k] = min(out[t, k], float(np.hypot(*(positions[t, j] - landmark))))
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_training_rewards_are_difference_rewards_of_the_task_formulas(seed):
    """Agent i is trained on r_i - t_i + sum_k t_k - sum_k t_k^{-i}, the counterfactual t^{-i}
    scored on signals rebuilt here from the positions with agent i left out (the landmark rows)
    and FAR in agent i's own row (the agent rows)."""
    assert DIFFERENCE.task_spec.signal_names >= AGENT_ROWS  # both kinds of rows are credited
    agents, reset_infos, steps, positions, first, second = random_episode(seed)
    n = len(agents)
    score = EpisodeScore(DIFFERENCE, agents)
    score.start(reset_infos)
    got = np.array([[r[a] for a in agents] for r in (score.step(infos, ended) for infos, ended in steps)])

    all_infos = [reset_infos, *(infos for infos, _ in steps)]
    actual = {
        name: np.array([[i[a]["stl_signals"][name] for a in agents] for i in all_infos]) for name in OWN.signal_names
    }
    own = payments(OWN, agents, actual)  # r: every formula, each row its own
    task = DIFFERENCE.task_spec
    t_actual = payments(task, agents, {name: actual[name] for name in task.signal_names})
    expected = np.empty_like(own)
    for i in range(n):
        cover_first = nearest_without(positions, first, i)
        without = {
            "cover_first": cover_first,
            "cover_second": nearest_without(positions, second, i),
            "visited_first": np.maximum.accumulate(cover_first <= EPS_1, axis=0).astype(float),
        }
        for name in AGENT_ROWS:
            without[name] = actual[name].copy()
            without[name][:, i] = FAR
        t_without = payments(task, agents, without)
        expected[:, i] = own[:, i] - t_actual[:, i] + t_actual.sum(axis=1) - t_without.sum(axis=1)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    assert not np.allclose(got, own)  # the credit changes what is trained on
    np.testing.assert_allclose(score.stl_return, own.sum(axis=0), rtol=1e-9)  # the report stays each row's own


def still_episode(agents_at, first, second) -> tuple[np.ndarray, EpisodeScore]:
    """A Simple Spread II episode of a built scene where every agent stays (no shield; the
    agents are far enough apart not to touch), scored on the landmark rows alone: ``([steps, n]
    task credit, the score)``, the task credit being the training reward less the agent's own
    reward without its own task payment."""
    env = simple_spread2.parallel_env(N=len(agents_at))
    env.reset(seed=0)
    place(env, agents_at, first, second)
    names = env.possible_agents
    score, own = EpisodeScore(LANDMARKS, names, flags=("visited_first",)), EpisodeScore(LANDMARKS_OWN, names)
    task = EpisodeScore(LANDMARKS.task_spec, names)
    raw = env.unwrapped
    infos = raw.scenario.infos(raw.world, raw.stl_signals())  # the built scene's, not the reset's
    for s in (score, own, task):
        s.start(infos)
    credit = []
    while env.agents:
        _, _, terminated, truncated, infos = env.step(dict.fromkeys(env.agents, 0))
        ended = [a for a in infos if terminated[a] or truncated[a]]
        trained, r, t = score.step(infos, ended), own.step(infos, ended), task.step(infos, ended)
        credit.append([trained[a] - (r[a] - t[a]) for a in names])
    return np.array(credit), score


def test_agents_that_are_each_others_double_earn_no_task_credit():
    """Agents 0 and 1 mirror each other across the line of every landmark: either one alone
    leaves every landmark as near, so neither adds anything; agent 2, on that line, does."""
    first, second = [[0.0, 0.5], [0.0, 0.9], [0.0, -0.9]], [[0.0, -0.5], [0.0, 0.1], [0.0, -0.2]]
    credit, _ = still_episode([[-0.25, 0.6], [0.25, 0.6], [0.0, -0.7]], first, second)
    np.testing.assert_allclose(credit[:, :2], 0.0, atol=1e-12)
    assert np.abs(credit[:, 2]).sum() > 1.0


def test_an_agent_nearest_to_no_landmark_earns_no_task_credit_and_a_lone_visitor_does():
    first, second = [[0.0, 0.05], [0.6, 0.0], [-0.6, 0.0]], [[0.0, 0.7], [0.6, 0.7], [-0.6, 0.7]]
    credit, score = still_episode([[0.0, 0.0], [0.6, 0.3], [3.0, 3.0]], first, second)
    np.testing.assert_allclose(credit[:, 2], 0.0, atol=1e-12)  # agent 2, far off
    assert credit[:, 0].sum() > 1.0  # agent 0 alone visits landmark 0 (and nears the rest)
    assert score.flags["visited_first"].tolist() == [True, False, False]


def test_a_difference_spec_needs_the_envs_counterfactual_signals():
    data = yaml.safe_load(spec_path("simple_coordination2").read_text())
    coordination = load_spec({**data, "credit": "difference"})
    env = simple_coordination2.parallel_env(N=3)
    _, infos = env.reset(seed=0)
    assert COUNTERFACTUAL_KEY not in infos["agent_0"]  # its rows are the agents' own landmarks
    with pytest.raises(STLError, match=r"agent 'agent_0'.s info has no 'stl_counterfactual'"):
        EpisodeScore(coordination, env.possible_agents).start(infos)
    alone = simple_spread2.parallel_env(N=1)
    _, infos = alone.reset(seed=0)
    with pytest.raises(STLError, match="no 'stl_counterfactual'"):
        EpisodeScore(DIFFERENCE, alone.possible_agents).start(infos)
    env = simple_spread2.parallel_env(N=3)
    _, infos = env.reset(seed=0)
    del infos["agent_1"][COUNTERFACTUAL_KEY]["cover_second"]
    with pytest.raises(STLError, match=r"agent 'agent_1'.s stl_counterfactual lack 'cover_second'"):
        EpisodeScore(DIFFERENCE, env.possible_agents).start(infos)
    infos["agent_1"][COUNTERFACTUAL_KEY]["cover_second"] = [0.0, 1.0]
    with pytest.raises(STLError, match=r"has shape \[2\], expected one value per agent row: \[3\]"):
        EpisodeScore(DIFFERENCE, env.possible_agents).start(infos)


def test_copies_step_alike_and_pickles_leave_the_credit_behind():
    agents, reset_infos, steps, *_ = random_episode(seed=3)
    score = EpisodeScore(DIFFERENCE, agents)
    score.start(reset_infos)
    for infos, ended in steps[:10]:
        score.step(infos, ended)
    twin = copy.deepcopy(score)
    assert twin.credit.task is score.credit.task
    for infos, ended in steps[10:]:
        assert twin.step(infos, ended) == score.step(infos, ended)
    shipped = pickle.loads(pickle.dumps(score))
    assert shipped.credit is None
    assert shipped.summary() == score.summary()
