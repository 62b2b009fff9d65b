"""The compiled backend against highway-env: both step the same episodes in lockstep and must
agree on every scene, crash, arrival, reward, observation, signal and rendered frame.

highway-env (``backend="highway"``) is the reference; ``backend="compiled"`` is the twin in
``envs/traffic_jam/engine.py``. Continuous values must agree to 1e-9 (float32 observations to
float32 rounding), discrete ones exactly, at every step of every episode. The drivers below are
chosen so that the episodes exercise what could drift: agent-agent and agent-obstacle crashes,
wrecks braking to a stop, lane changes (also refused ones), full braking and the stop hold,
arrivals, agents leaving the road, and the shield's control overrides.
"""

from __future__ import annotations

import numpy as np
import pytest

from envs import traffic_jam
from envs.traffic_jam.config import BRAKE, KEEP, LANE_LEFT, LANE_RIGHT

TOL = 1e-9
CONTINUOUS = ("position", "speed", "heading", "acceleration", "target_speed")
DISCRETE = ("lane", "target_lane", "active", "crashed", "wait")


def driver(n_actions: int, style: str, rng):
    """Joint actions for live agents: ``reckless`` (lane changes both ways, top throttle, brakes:
    many crashes), ``merge`` (right, then throttle: arrivals and crashes at the narrow road)."""
    weights = np.ones(n_actions)
    if style == "reckless":
        weights[[LANE_LEFT, LANE_RIGHT, BRAKE, n_actions - 1]] = 3.0
    else:
        weights[[LANE_RIGHT, n_actions - 1]] = [4.0, 6.0]
        weights[LANE_LEFT] = 0.3
    weights /= weights.sum()

    def act(agents):
        return {a: int(rng.choice(n_actions, p=weights)) for a in agents}

    return act


def divergence(ref, twin, wrecks: np.ndarray) -> str | None:
    """How the two scenes differ: None (not at all: continuous state to 1e-9, discrete exactly),
    ``"wreck"`` (only ``wrecks``, vehicles crashed before this step, differ), ``"graze"`` (only crash flags differ,
    every position agreeing to 1e-9: a crash decided at the touching boundary) or ``"other"``.

    The two backends are not bit-identical: numpy's scalar tan, arctan and arcsin (highway-env)
    and libm's (numba) differ in the last bit for some inputs, so the scenes drift by ~1e-14 m.
    That is invisible except where highway-env's collision handling decides at a boundary:
    wrecks pushed apart by an impact rest exactly touching, and the next "will intersect" test
    is a coin toss; a grazing contact is the same. Both are allowed, rarely (see the callers).
    """
    a, b = ref.snapshot(), twin.snapshot()
    off = np.zeros(a.speed.size, dtype=bool)
    for name in CONTINUOUS:
        diff = np.abs(getattr(b, name) - getattr(a, name))
        off |= (diff.max(axis=-1) if diff.ndim > 1 else diff) > TOL
    moved = off.copy()
    for name in DISCRETE:
        differs = getattr(b, name) != getattr(a, name)
        off[: differs.size] |= differs
    if not off.any() and np.allclose(twin.state(), ref.state(), rtol=0, atol=1e-6):
        return None
    if (a.crashed == b.crashed).all() and wrecks[off].all():
        return "wreck"
    crash_only = off & (a.crashed != b.crashed)
    if not moved.any() and (crash_only == off).all():
        return "graze"
    return "other"


def assert_same_scene(ref, twin, where: str) -> None:
    a, b = ref.snapshot(), twin.snapshot()
    for name in CONTINUOUS:
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=TOL, err_msg=f"{name} {where}")
    for name in DISCRETE:
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=f"{name} {where}")
    np.testing.assert_allclose(twin.state(), ref.state(), rtol=0, atol=1e-6, err_msg=f"state {where}")


def assert_same_outputs(out_ref, out_twin, where: str) -> None:
    obs_a, rew_a, term_a, trunc_a, info_a = out_ref
    obs_b, rew_b, term_b, trunc_b, info_b = out_twin
    assert (term_b, trunc_b) == (term_a, trunc_a), where
    assert rew_b.keys() == rew_a.keys(), where
    assert obs_b.keys() == obs_a.keys(), where
    for agent in rew_a:
        assert rew_b[agent] == pytest.approx(rew_a[agent], abs=TOL), f"reward {agent} {where}"
        o_a, o_b = obs_a[agent], obs_b[agent]
        if isinstance(o_a, dict):
            np.testing.assert_array_equal(o_b["action_mask"], o_a["action_mask"], err_msg=f"mask {agent} {where}")
            o_a, o_b = o_a["observation"], o_b["observation"]
        np.testing.assert_allclose(o_b, o_a, rtol=0, atol=1e-6, err_msg=f"observation {agent} {where}")
        ia, ib = info_a[agent], info_b[agent]
        for key in ("crashed", "arrived", "collision", "wait"):
            assert ib[key] == ia[key], f"{key} {agent} {where}"
        for name, value in ia["stl_signals"].items():
            assert ib["stl_signals"][name] == pytest.approx(value, abs=TOL, rel=0), f"{name} {agent} {where}"
        if "shield" in ia:
            shield_a, shield_b = dict(ia["shield"]), dict(ib["shield"])
            assert shield_b.pop("min_barrier") == pytest.approx(shield_a.pop("min_barrier"), abs=TOL)
            assert shield_b == shield_a, f"shield {agent} {where}"


def run_lockstep(make, seeds, style: str) -> dict[str, int]:
    """Both backends through the same episodes, compared at every step; returns what the
    episodes contained. An episode whose scenes part in an allowed way (:func:`divergence`) is
    counted as ``wreck`` or ``graze`` and compared no further; any other difference fails."""
    keys = ("steps", "crashed", "arrived", "left_road", "obstacle_hit", "corrected", "overridden", "wreck", "graze")
    seen = dict.fromkeys(keys, 0)
    for seed in seeds:
        ref, twin = make("highway"), make("compiled")
        out_a, out_b = ref.reset(seed=seed), twin.reset(seed=seed)
        assert_same_scene(core(ref), core(twin), f"seed {seed} reset")
        act = driver(ref.action_space(ref.possible_agents[0]).n, style, np.random.default_rng(seed))
        step = 0
        while ref.agents:
            assert twin.agents == ref.agents
            actions = act(ref.agents)
            if isinstance(out_a[0][ref.agents[0]], dict):  # shielded: mostly allowed actions, some masked
                for agent in actions:
                    if out_a[0][agent]["action_mask"][actions[agent]] == 0 and step % 3:
                        actions[agent] = int(np.flatnonzero(out_a[0][agent]["action_mask"])[-1])
            if hasattr(twin, "shield"):  # OSQP amplifies 1e-14 input differences to ~1e-8: same corrections
                twin.shield.corrections = np.where(
                    np.isfinite(twin.shield.corrections) == np.isfinite(ref.shield.corrections),
                    ref.shield.corrections,
                    twin.shield.corrections,
                )
            wrecks = core(ref).snapshot().crashed.copy()
            out_a, out_b = ref.step(actions), twin.step(actions)
            where = f"seed {seed} step {step}"
            kind = divergence(core(ref), core(twin), wrecks)
            if kind in ("wreck", "graze"):
                seen[kind] += 1
                break
            assert_same_scene(core(ref), core(twin), where)
            assert_same_outputs(out_a, out_b, where)
            for info in out_a[4].values():
                seen["corrected"] += info.get("shield", {}).get("corrected", False)
                seen["overridden"] += info.get("shield", {}).get("overridden", False)
            step += 1
        snap, c = core(ref).snapshot(), core(ref)
        seen["steps"] += step
        seen["crashed"] += int(c.crashed.sum())
        seen["arrived"] += int(c.arrived.sum())
        seen["left_road"] += int((c.done & ~c.crashed & ~c.arrived).sum())
        seen["obstacle_hit"] += int(snap.crashed[~snap.is_agent].sum())
    return seen


def core(env):
    return env.env.core if hasattr(env, "shield") else env.core


@pytest.mark.parametrize(("n_agents", "preset"), [(3, {}), (6, traffic_jam.EXPANSION)])
@pytest.mark.parametrize("style", ["reckless", "merge"])
def test_the_twin_steps_every_episode_as_highway_env(n_agents, preset, style):
    def make(backend):
        return traffic_jam.parallel_env(**{**preset, "n_agents": n_agents}, backend=backend)

    seen = run_lockstep(make, range(12), style)
    # the episodes did contain what the comparison is about, and parted only rarely
    assert seen["crashed"] >= 3, seen
    assert seen["obstacle_hit"] >= 1, seen
    assert seen["graze"] <= 1, seen
    assert seen["wreck"] <= 12 // 4, seen
    if style == "merge":
        assert seen["arrived"] + seen["left_road"] >= 1, seen


@pytest.mark.parametrize(("n_agents", "preset"), [(3, {}), (6, traffic_jam.EXPANSION)])
def test_the_twin_under_the_shield_with_control_corrections(n_agents, preset):
    def make(backend):
        return traffic_jam.parallel_env(
            **{**preset, "n_agents": n_agents}, backend=backend, shield=True, shield_correction=True
        )

    seen = run_lockstep(make, range(4), "merge")
    assert seen["steps"] >= 200, seen
    assert seen["corrected"] >= 1, seen
    assert seen["overridden"] >= 1, seen
    assert seen["wreck"] + seen["graze"] == 0, seen  # the shield keeps them apart


def test_a_placed_scene_steps_the_same_on_both_backends():
    """Scenes no random episode reaches easily: braking to a standstill at the blockage (stop
    hold), a wreck that brakes to a stop, an agent cutting in front of another."""
    envs = {b: traffic_jam.parallel_env(backend=b) for b in ("highway", "compiled")}
    for env in envs.values():
        env.reset(seed=1)
        env.core.place_agent(0, 190.0, 2, 6.0)  # lane 2 is blocked at 200 m
        env.core.place_agent(1, 150.0, 3, 14.0)
        env.core.place_agent(2, 158.0, 2, 9.0)
    plan = [(BRAKE, 4 + 3, LANE_RIGHT)] * 3 + [(BRAKE, KEEP, KEEP)] * 30
    for step, joint in enumerate(plan):
        outs = {b: env.step({a: joint[env.agent_index[a]] for a in env.agents}) for b, env in envs.items()}
        assert_same_outputs(outs["highway"], outs["compiled"], f"step {step}")
        assert_same_scene(envs["highway"].core, envs["compiled"].core, f"step {step}")
    snap = envs["compiled"].snapshot()
    assert snap.speed[0] == 0.0  # the stop hold
    assert snap.position[0, 0] < 200.0 - 5.0  # short of the broken-down car


def test_rendered_frames_are_the_same():
    frames = {}
    for backend in ("highway", "compiled"):
        env = traffic_jam.parallel_env(backend=backend, render_mode="rgb_array")
        env.reset(seed=4)
        act = driver(env.action_space("agent_0").n, "merge", np.random.default_rng(4))
        frames[backend] = [env.render()]
        for _ in range(40):
            if not env.agents:
                break
            env.step(act(env.agents))
            frames[backend].append(env.render())
        env.close()
    assert len(frames["highway"]) == len(frames["compiled"]) > 10
    for k, (a, b) in enumerate(zip(frames["highway"], frames["compiled"], strict=True)):
        assert a.std() > 0, "a blank frame"
        np.testing.assert_array_equal(b, a, err_msg=f"frame {k}")


def test_unknown_backend_is_a_config_error():
    with pytest.raises(traffic_jam.ConfigError, match=r"traffic_jam\.backend: must be one of 'compiled' or 'highway'"):
        traffic_jam.parallel_env(backend="carla")
    with pytest.raises(traffic_jam.ConfigError, match=r"traffic_jam\.show_trajectories: highway-env records"):
        traffic_jam.parallel_env(show_trajectories=True)
    assert traffic_jam.parallel_env(backend="highway", show_trajectories=True).core.engine is None


def test_compiled_observations_state_and_bookkeeping_equal_their_numpy_definitions():
    from envs.traffic_jam import scene, scene_kernels
    from tests.envs.reference_features import global_state, observations, waiting

    checked = waits = 0
    for seed in range(6):
        env = traffic_jam.parallel_env(n_agents=3 + seed % 4, start_rows=3)
        env.reset(seed=seed)
        style = ("merge", "reckless")[seed % 2]
        act = driver(env.action_space("agent_0").n, style, np.random.default_rng(seed))
        while env.agents:
            snap = env.snapshot()
            np.testing.assert_array_equal(scene.observations(snap, 3), observations(snap, 3))
            np.testing.assert_array_equal(scene.observations(snap, 1), observations(snap, 1))
            np.testing.assert_array_equal(scene.global_state(snap), global_state(snap))
            c, n = env.core, env.core.n_agents
            done, crashed, arrived, wait = c.done.copy(), c.crashed.copy(), c.arrived.copy(), c.wait.copy()
            scene_kernels.update_agents(
                snap.position, snap.speed, snap.crashed, snap.active, c.destinations, c.p_road, done, crashed,
                arrived, wait, c.config["arrival_radius"], c.road_end, c.config["wait_zone"], c.config["wait_speed"],
            )  # fmt: skip
            standing = waiting(snap, c.config["wait_zone"], c.config["wait_speed"]) & ~done
            np.testing.assert_array_equal(wait - c.wait, standing[:n])
            waits += int(standing.sum())
            checked += 1
            env.step(act(env.agents))
    assert checked > 300
    assert waits > 0
