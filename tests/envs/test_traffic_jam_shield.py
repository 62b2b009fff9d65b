"""The STL safety shield on Traffic-jam: hand-built scenes, the mask contract, the guarantee."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import yaml
from pettingzoo.test import parallel_api_test

from envs import traffic_jam
from envs.specs import spec_path
from envs.traffic_jam.config import BRAKE, KEEP, LANE_LEFT, LANE_RIGHT
from envs.traffic_jam.expert import expert_policy
from envs.traffic_jam.model import TrafficJamModel
from stlmarl.shield import Shield, backup
from stlmarl.shield import kernels as shield_kernels
from stlmarl.stl import load_spec

from .test_traffic_jam import place

SPEC = load_spec(spec_path("traffic_jam"))
FASTEST = 4 + len(traffic_jam.DEFAULTS["throttle_levels"]) - 1  # +4 m/s


def one_agent(x: float, lane: int, speed: float, **kwargs):
    env = traffic_jam.parallel_env(n_agents=1, shield=True, **kwargs)
    env.reset(seed=0)
    place(env.env, 0, x, lane, speed)
    env._update_mask()
    return env


def test_closing_in_fast_on_a_stopped_car_forbids_speeding_up_and_allows_braking():
    # lane 2 is blocked at x = 200: 31 m to go, 22.5 to stop and 6 m to keep (turn_room)
    env = one_agent(200.0 - 36.0, 2, 15.0)
    mask = env._mask[0]
    assert not mask[FASTEST]
    assert mask[BRAKE]
    far = one_agent(40.0, 2, 10.0)
    assert far._mask[0].all()


def test_two_agents_the_follower_may_not_accelerate_into_the_leader():
    env = traffic_jam.parallel_env(n_agents=2, shield=True)
    env.reset(seed=0)
    place(env.env, 0, 100.0, 3, 14.0)
    place(env.env, 1, 126.0, 3, 2.0, target_speed=2.0)
    env._update_mask()
    assert not env._mask[0, FASTEST]
    assert env._mask[0, BRAKE]
    assert env._mask[1, FASTEST]  # the leader has nobody ahead


def test_a_lane_change_that_cuts_in_front_of_a_follower_is_forbidden():
    env = traffic_jam.parallel_env(n_agents=2, shield=True)
    env.reset(seed=0)
    place(env.env, 0, 100.0, 3, 12.0)  # follower in lane 3
    place(env.env, 1, 104.0, 2, 6.0, target_speed=6.0)  # slower, just ahead, one lane left
    env._update_mask()
    assert not env._mask[1, 2]  # agent 1 may not change right into agent 0's path
    assert env._mask[1, LANE_LEFT]


NEAR_STOP = 200.0 - 5.0 - 1.2  # 1.2 m behind a stopped car at 2 m/s: barrier -0.2


def test_the_mask_is_never_empty_and_a_hopeless_scene_falls_back_to_the_safest_action():
    # already inside the safe distance and still closing in: no action keeps the barrier from
    # shrinking, so the shield falls back to the one with the largest barrier after a step
    # (the stopped car is an agent in the open lane: behind a broken-down car, turn_room would
    # rank turning out first, see the note in the spec)
    env = traffic_jam.parallel_env(n_agents=2, shield=True)
    env.reset(seed=0)
    place(env.env, 0, NEAR_STOP, 3, 2.0)
    place(env.env, 1, 200.0, 3, 0.0, target_speed=0.0)
    env._update_mask()
    assert env._mask[0].tolist() == [i == BRAKE for i in range(8)]
    assert env.shield.fell_back[0]
    rng = np.random.default_rng(0)
    env = traffic_jam.expansion_parallel_env(shield=True)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        while env.agents:
            for agent in env.agents:
                assert obs[agent]["action_mask"].any()
            obs, *_ = env.step({a: int(rng.integers(8)) for a in env.agents})  # masked ones are replaced


def test_infeasible_qps_and_nan_states_fall_back_never_raise():
    # 1 m gap at 15 m/s to the broken-down car ahead, an agent at 5 m/s beside on the right (2 m
    # ahead, 2 m lateral): a crash no control avoids, and no lane change rescues
    env = traffic_jam.parallel_env(n_agents=2, shield=True)
    env.reset(seed=0)
    place(env.env, 0, 200.0 - 6.0, 2, 15.0)
    place(env.env, 1, 200.0 - 4.0, 3, 5.0)
    spec = load_spec(spec_path("traffic_jam"))
    eager = Shield(spec, TrafficJamModel(env.env.core.config), correction=True, band=np.inf)
    mask = eager.mask(env.snapshot())
    assert mask[0].any()
    assert eager.last.qp_solves >= 1
    assert eager.last.qp_infeasible >= 1  # some actions cannot be rescued: reported, not raised
    env._update_mask()
    snap = env.snapshot()
    broken = snap.replace(speed=np.where(np.arange(len(snap.speed)) == 0, np.nan, snap.speed))
    mask = env.shield.mask(broken)
    assert mask[0].sum() == 1
    assert env.shield.last.fallbacks == 2  # agent 1 beside it cannot be judged either


def edited_spec(tmp_path, section: str, key: str, value: float) -> str:
    """A copy of the Traffic-jam spec with ``data[section][key] = value``, as a path."""
    data = yaml.safe_load(spec_path("traffic_jam").read_text())
    data[section][key] = value
    path = tmp_path / f"{key}.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def first_agent_masks(specs, n_agents: int, scene: list[tuple[int, float, int, float]]) -> list[np.ndarray]:
    """Agent 0's mask in the test ``scene`` ((agent, x, lane, speed) each) under each spec path
    (None: the shipped spec)."""
    masks = []
    for spec in specs:
        env = traffic_jam.parallel_env(n_agents=n_agents, shield=True, shield_spec=spec)
        env.reset(seed=0)
        for i, x, lane, speed in scene:
            place(env.env, i, x, lane, speed)
        env._update_mask()
        masks.append(env._mask[0].copy())
    return masks


def test_editing_the_safety_margin_in_the_spec_changes_the_mask(tmp_path):
    wide = edited_spec(tmp_path, "constants", "eps_1", 50.0)  # keep 50 m to every leader
    masks = first_agent_masks((None, wide), 1, [(0, 200.0 - 60.0, 2, 8.0)])
    assert masks[0][FASTEST]
    assert not masks[1][FASTEST]


def test_a_lane_change_next_to_another_car_keeps_the_cut_in_margin(tmp_path):
    # agent 0 (lane 1) moving right puts agent 1 (lane 3, 8 m ahead, same speed) into its right
    # lane term at a 6 m lateral box gap, less as it comes over: h' under 5 m. With the
    # spec's cut_in_margin 5 that is refused; with 0 (only h' >= 0 asked of a barrier that had
    # no leader) it is allowed
    assert SPEC.shield["cut_in_margin"] == 5.0
    lenient = edited_spec(tmp_path, "shield", "cut_in_margin", 0.0)
    masks = first_agent_masks((None, lenient), 2, [(0, 100.0, 1, 10.0), (1, 108.0, 3, 10.0)])
    assert not masks[0][LANE_RIGHT]
    assert masks[1][LANE_RIGHT]
    assert masks[0][LANE_LEFT]  # lane 0 has nobody: no leader appears


def test_a_far_leader_does_not_make_a_cut_in_harder_than_no_leader(tmp_path):
    # agent 0 waits in lane 2 behind the blockage; agent 1 stands in lane 3, 19 m behind it;
    # agent 2 drives 90 m ahead of agent 1 in lane 3. Moving over puts agent 0 in front of
    # agent 1 with some 13 m of barrier left. The plain CBF (cut_in_margin 0) would ask agent 1's
    # barrier, 87 m to agent 2, to stay above half that; the spec's margin asks min(43, 5 m)
    masks = [
        first_agent_masks((spec,), 3, [(0, 186.0, 2, 0.0), (1, 167.0, 3, 0.0), (2, 257.0, 3, 20.0)])[0]
        for spec in (None, edited_spec(tmp_path, "shield", "cut_in_margin", 0.0))
    ]
    assert masks[0][LANE_RIGHT]
    assert not masks[1][LANE_RIGHT]
    alone = first_agent_masks((None,), 3, [(0, 186.0, 2, 0.0), (1, 167.0, 3, 0.0), (2, 40.0, 0, 0.0)])[0]
    assert alone[LANE_RIGHT]  # no leader ahead of agent 1 at all: the same margin


def test_a_masked_action_is_never_executed():
    env = one_agent(200.0 - 33.0, 2, 15.0)
    _, _, _, _, infos = env.step({"agent_0": FASTEST})
    assert infos["agent_0"]["shield"]["overridden"]
    assert env.snapshot().target_speed[0] <= 15.0  # not sped up
    assert infos["agent_0"]["shield"]["removed"] >= 1


def test_pettingzoo_api_with_masks():
    parallel_api_test(traffic_jam.parallel_env(shield=True), num_cycles=100)
    env = traffic_jam.parallel_env(shield=True)
    obs, _ = env.reset(seed=1)
    assert env.observation_space("agent_0").contains(obs["agent_0"])
    assert obs["agent_0"]["action_mask"].dtype == np.int8


def test_corrections_are_applied_as_control_overrides():
    """An action allowed thanks to a CBF-QP correction runs with the corrected control: the
    vehicles' next state is the model's prediction under that control, not under the nominal one."""
    env = traffic_jam.parallel_env(shield=True, shield_correction=True)
    model = env.shield.model
    rng = np.random.default_rng(3)
    checked = mattered = 0
    for seed in range(10):
        _obs, _ = env.reset(seed=seed)
        while env.agents:
            corrected = np.isfinite(env.shield.corrections[..., 0])
            joint = np.full(model.n_agents, KEEP)
            controls = np.full((model.n_agents, 2), np.nan)
            for agent in env.agents:
                i = env.env.agent_index[agent]
                options = np.flatnonzero(corrected[i] & env._mask[i])
                joint[i] = options[0] if len(options) else rng.choice(np.flatnonzero(env._mask[i]))
                controls[i] = env.shield.corrections[i, joint[i]]
            before = env.snapshot()
            _, _, _, _, infos = env.step({a: int(joint[env.env.agent_index[a]]) for a in env.agents})
            if not any(info["shield"]["corrected"] for info in infos.values()) or env.env.core.crashed.any():
                continue
            with_correction = model.predict(before, joint[None], controls[None])
            nominal = model.predict(before, joint[None])
            after, moving = env.snapshot(), before.active[: model.n_agents]
            n = model.n_agents
            np.testing.assert_allclose(after.position[:n][moving], with_correction.position[0, :n][moving], atol=1e-9)
            np.testing.assert_allclose(after.speed[:n][moving], with_correction.speed[0, :n][moving], atol=1e-9)
            mattered += np.abs(after.position[:n] - nominal.position[0, :n]).max() > 1e-6
            checked += 1
    assert checked >= 1, "no QP correction was needed in these episodes"
    assert mattered >= 1, "no corrected control ever differed from the nominal one"


def guarantee_policy(name: str, env, rng):
    """Policies over the allowed actions that reach the narrow road: ``random``; ``go-open``
    (to the open lane, then the fastest allowed throttle); ``aggressive`` (a lane change whenever
    one is allowed, else the top allowed throttle: cut-ins and speed)."""
    core, open_lane = env.env.core, env.env.core.config["open_lane"]

    def act(agent: str, mask: np.ndarray) -> int:
        allowed = np.flatnonzero(mask)
        if name == "random":
            return int(rng.choice(allowed))
        throttles = [a for a in allowed if a > BRAKE]
        fastest = int(max(throttles)) if throttles else int(allowed[np.argmin(np.abs(allowed - KEEP))])
        if name == "go-open":
            i = env.env.agent_index[agent]
            if core.snapshot().target_lane[i] != open_lane and LANE_RIGHT in allowed:
                return LANE_RIGHT
            return fastest
        changes = [a for a in allowed if a in (LANE_LEFT, LANE_RIGHT)]
        return int(rng.choice(changes)) if changes and rng.random() < 0.5 else fastest

    return act


def run_guarantee(factory, policy: str, seeds: int | range) -> dict[str, float]:
    """Episodes under the shield (``seeds``: a count from 0, or a range), checking at every step
    the barrier invariant: from a state whose barriers are all >= 0 (active agents) no agent
    falls back, and after the step every barrier is still >= 0. ``policy``: one of
    :func:`guarantee_policy`'s, or ``expert`` (:mod:`envs.traffic_jam.expert`). Returns the counts
    the assertions read."""
    env = factory(shield=True)
    shield, model = env.shield, env.shield.model
    out = {"collisions": 0, "fallbacks_from_safe": 0, "left_safe_set": 0, "arrived": 0, "agents": 0}
    out["min_barrier_after_safe"] = np.inf
    expert = expert_policy(env) if policy == "expert" else None
    for seed in range(seeds) if isinstance(seeds, int) else seeds:
        rng = np.random.default_rng(seed)
        act = guarantee_policy(policy, env, rng) if expert is None else None
        obs, _ = env.reset(seed=seed)
        while env.agents:
            before = env.snapshot()
            active = model.active_agents(before)
            inside = bool((shield.barrier_values(before)[active] >= 0).all())
            if inside and (shield.fell_back & active).any():
                out["fallbacks_from_safe"] += 1
            actions = expert(obs) if expert else {a: act(a, obs[a]["action_mask"]) for a in env.agents}
            obs, *_ = env.step(actions)
            after = env.snapshot()
            still = active & model.active_agents(after)
            if inside and still.any():
                least = float(shield.barrier_values(after)[still].min())
                out["min_barrier_after_safe"] = min(out["min_barrier_after_safe"], least)
                out["left_safe_set"] += least < -1e-9
        core = env.env.core
        out["collisions"] += core.collision
        out["arrived"] += int(core.arrived.sum())
        out["agents"] += core.n_agents
    return out


@pytest.mark.parametrize("policy", ["random", "go-open", "aggressive"])
@pytest.mark.parametrize("factory", [traffic_jam.parallel_env, traffic_jam.expansion_parallel_env])
def test_the_guarantee_no_collision_and_the_barriers_stay_invariant(factory, policy):
    """The shield's guarantee under policies that merge, cut in and pass the narrow road: no
    collision, no fallback from inside the safe set, no barrier below 0 after a step from it.
    ``go-open`` must also get agents through (a shield that only allowed braking would pass the
    rest)."""
    expansion = factory is traffic_jam.expansion_parallel_env
    # 30 episodes, Expansion's 15 (6 agents: twice the steps; bench.shield_safety runs 200 of each)
    r = run_guarantee(factory, policy, 15 if expansion else 30)
    assert r["collisions"] == 0, r
    if policy == "go-open":
        assert r["arrived"] / r["agents"] >= 0.15, r
    # Expansion's aggressive policy (both cars of a merge swinging over at once) once left the safe
    # set by up to 0.34 m in these seeds, until lane changes kept a cut-in margin; its go-open
    # policy fell back once from a safe state (seed 14, step 35: a car mid-change at 45 degrees
    # beside one moving over two lanes to its left), until a car still changing lanes answered
    # for the others whatever its command (stlmarl.shield.backup): strict for every policy now
    assert r["fallbacks_from_safe"] == 0, r
    assert r["left_safe_set"] == 0, r


#: the denser six-agent Traffic-jam (two start rows, as the issue's report): seed 5081369 is pinned
DENSE = functools.partial(traffic_jam.parallel_env, n_agents=6)


@pytest.mark.parametrize(
    ("factory", "seeds"),
    [(traffic_jam.parallel_env, 60), (traffic_jam.expansion_parallel_env, 24), (DENSE, 20)],
    ids=["traffic_jam", "expansion", "dense"],
)
def test_the_expert_keeps_the_invariant_and_gets_through(factory, seeds):
    """The scripted expert merges in zipper order, creeps through lane changes beside standing
    cars and goes at full throttle once in the open lane: the guarantee holds for it on many
    seeds (no collision, no fallback from a safe state, no barrier below 0 after a step from
    one), and it gets most agents through (measured with this check on seeds 0-499, 2026-12-24:
    99.2% / 92.8% / 88.8% arriving, none of the three violations)."""
    r = run_guarantee(factory, "expert", seeds)
    assert r["collisions"] == 0, r
    assert r["fallbacks_from_safe"] == 0, r
    assert r["left_safe_set"] == 0, r
    assert r["arrived"] / r["agents"] >= 0.8, r


@pytest.mark.parametrize("seed", [5081369, 64, 22])
def test_pinned_scenes_of_cars_still_changing_lanes(seed):
    """Reports on six agents, the expert. Seed 5081369: agent 0 crept through its lane change
    (lane 1 to 2) at 45 degrees beside agent 5, standing in lane 3, each step bringing its
    turned box nearer; after 40 steps even its braking took agent 5's barrier below 0, and agent
    5, which can do nothing standing, had no certified action (a fallback, with every barrier at
    0.023 or more). Seed 64, step 18: the same kind of fallback, which only the look ahead's
    rule (stlmarl.shield.backup, step 1) prevents. Seed 22, step 34: agent 3 sped up out of its
    lane change into lane 3 while agent 5 kept its speed through its own into lane 2, each
    certified against the other braking; together they took agent 3's barrier to -0.066, which
    only the joint check (step 3) prevents. A vehicle still changing lanes answers for the
    others whatever its agent commands: nothing falls back, nothing leaves the safe set."""
    r = run_guarantee(DENSE, "expert", range(seed, seed + 1))
    assert (r["collisions"], r["fallbacks_from_safe"], r["left_safe_set"]) == (0, 0, 0), r


def test_shield_uses_the_spec_gamma():
    env = traffic_jam.parallel_env(shield=True)
    assert env.shield.gamma == load_spec(spec_path("traffic_jam")).shield["gamma"]
    shield = Shield(load_spec(spec_path("traffic_jam")), TrafficJamModel(env.env.core.config), gamma=1.0)
    assert shield.gamma == 1.0
    assert shield.model.reference_action == KEEP


def test_a_batched_mask_equals_the_masks_one_env_at_a_time():
    """Shield.mask_batch (one pass for several envs, as the RLlib connector uses it) gives the
    same masks and fallbacks as Shield.mask per env, on scenes reached by random shielded play."""
    envs = [traffic_jam.parallel_env(shield=True) for _ in range(3)]
    batch_shield = envs[0].shield
    rng = np.random.default_rng(4)
    observations = [env.reset(seed=10 + i)[0] for i, env in enumerate(envs)]
    compared = 0
    for _ in range(60):
        if not all(env.agents for env in envs):
            break
        snapshots = [env.env.snapshot() for env in envs]
        singles = [traffic_jam.parallel_env(shield=True).shield for _ in envs]
        expected = [shield.mask(snap) for shield, snap in zip(singles, snapshots, strict=True)]
        masks, fell_back = batch_shield.mask_batch(snapshots)
        np.testing.assert_array_equal(masks, np.stack(expected))
        np.testing.assert_array_equal(fell_back, np.stack([s.fell_back for s in singles]))
        compared += int((~masks).sum())
        for i, env in enumerate(envs):
            observations[i], *_ = env.step(
                {a: int(rng.choice(np.flatnonzero(observations[i][a]["action_mask"]))) for a in env.agents}
            )
    assert compared > 0  # some actions were masked: the comparison is not all-True against all-True


def test_scenes_of_different_configurations_do_not_stack():
    a = traffic_jam.parallel_env()
    b = traffic_jam.parallel_env(blockage_position=150.0)
    a.reset(seed=0)
    b.reset(seed=0)
    with pytest.raises(ValueError, match="cannot stack"):
        a.scenario_model().stack([a.snapshot(), b.snapshot()])


def test_a_car_driven_at_a_broken_down_car_keeps_room_to_turn_out_and_gets_through():
    # the fastest allowed throttle straight at the broken-down car in lane 2: the shield stops it
    # at least D_turn (6 m) behind it (turn_room); from there it can still steer into the open
    # lane and arrive. Without turn_room it would stop 1 m behind and be stuck for good.
    env = one_agent(120.0, 2, 10.0)
    obs = {"agent_0": {"action_mask": env._mask[0].astype(np.int8)}}
    least_gap = np.inf
    for _ in range(60):  # straight at it
        allowed = np.flatnonzero(obs["agent_0"]["action_mask"])
        throttles = [a for a in allowed if a > BRAKE]
        obs, *_ = env.step({"agent_0": int(max(throttles)) if throttles else int(allowed[0])})
        snap = env.snapshot()
        least_gap = min(least_gap, float(traffic_jam.scene.blocked_gap(snap)[0]))
    assert snap.speed[0] < 0.5
    assert least_gap >= SPEC.constants["D_turn"] - 1e-6
    for _ in range(90):  # then out into the open lane and through
        if not env.agents:
            break
        allowed = np.flatnonzero(obs["agent_0"]["action_mask"])
        if env.snapshot().target_lane[0] != 3 and LANE_RIGHT in allowed:
            action = LANE_RIGHT
        else:
            throttles = [a for a in allowed if a > BRAKE]
            action = int(max(throttles)) if throttles else KEEP
        obs, *_ = env.step({"agent_0": action})
    assert env.env.core.arrived[0]


def reference_viable(shield, scenes, h_start, checked):
    """The look ahead's definition, one scene and one step at a time: ``(ok [M], step of
    failure [M], 0 where none)``."""
    model = shield.model
    ok, failed_at = np.ones(len(h_start), dtype=bool), np.zeros(len(h_start), dtype=int)
    busy = model.maneuvering(scenes)
    least = np.where(checked[..., None], h_start, np.inf).min(axis=(1, 2))
    brake = np.full((1, model.n_agents), model.worst_action)
    for m in np.flatnonzero(busy & (least <= model.slack(scenes))):
        scene, h_prev = model.select(scenes, (np.array([m]),)), h_start[m : m + 1]
        for t in range(model.lookahead_steps):
            scene = model.select(model.predict(scene, brake), (np.array([0]), np.array([0])))
            h_next = shield.barrier_values(scene)
            if ((h_next < np.where(h_prev >= 0, 0.0, h_prev) - 1e-9) & checked[m][None, :, None]).any():
                ok[m], failed_at[m] = False, t + 1
                break
            if not model.maneuvering(scene)[0]:
                break
            h_prev = h_next
    return ok, failed_at


def test_the_look_ahead_is_its_step_by_step_definition():
    """``backup.viable`` (the braking look ahead, several steps per compiled call) decides as
    the plain loop does on rows of random unshielded play, including rows that fail only some
    steps into the look ahead (a check of the first step alone would pass them)."""
    env = traffic_jam.parallel_env()
    shield = Shield(load_spec(spec_path("traffic_jam")), env.scenario_model())
    model = shield.model
    rng = np.random.default_rng(7)
    decided, expected, late = [], [], 0
    for seed in range(6):
        env.reset(seed=seed)
        for _ in range(40):
            if not env.agents:
                break
            joint = rng.integers(0, model.n_actions, size=(1, 16, model.n_agents))
            scenes = model.select(
                model.predict(model.stack([env.snapshot()]), joint), (np.zeros(16, int), np.arange(16))
            )
            h, checked = shield.barrier_values(scenes), model.active_agents(scenes)
            decided.append(backup.viable(shield, scenes, h, checked))
            ok, failed_at = reference_viable(shield, scenes, h, checked)
            expected.append(ok)
            late += int((failed_at >= 2).sum())
            env.step({a: int(rng.integers(model.n_actions)) for a in env.agents})  # unshielded
    np.testing.assert_array_equal(np.concatenate(decided), np.concatenate(expected))
    assert late > 0  # some rows break a barrier only steps into the look ahead


def test_two_lane_changes_toward_each_other_are_refused_by_the_look_ahead_alone():
    """The look ahead, end to end. Agent 1 swings from lane 1 into lane 0 (two steps under way,
    still turned); agent 0 drives level with it in lane 3, both at 8 m/s. Each may move one lane
    toward the middle, but not both at once: their boxes, turned by the change, end up side by
    side in lanes 1 and 2 closer than the safe distance, about nine steps later, however both
    brake. One step shows nothing, so only the look ahead refuses the two lane changes (a look
    ahead of one step, or none, allows them); the simulator confirms it."""

    def scene():
        env = traffic_jam.parallel_env(n_agents=2, shield=True)
        env.reset(seed=0)
        place(env.env, 0, 130.0, 3, 8.0, target_speed=8.0)
        place(env.env, 1, 134.0, 1, 8.0, target_speed=8.0)
        env.env.step({"agent_0": KEEP, "agent_1": LANE_LEFT})  # unshielded: the scene's history
        env.env.step({"agent_0": KEEP, "agent_1": KEEP})
        env._update_mask()
        return env

    env = scene()
    shield, model, snap = env.shield, env.shield.model, env.snapshot()
    assert model.maneuvering(model.stack([snap]))[0]  # agent 1's change is under way
    assert (shield.barrier_values(snap) >= 0).all()
    assert not env._mask[0, LANE_LEFT]
    assert not env._mask[1, LANE_RIGHT]
    assert env._mask[:, KEEP].all()
    assert not shield.fell_back.any()
    model.lookahead_steps = 1  # (an instance attribute over the class's)
    assert shield.mask(snap)[[0, 1], [LANE_LEFT, LANE_RIGHT]].all()  # one step ahead shows nothing

    def least_barrier(first: dict[str, int]) -> list[float]:
        """The least barrier after each step in the simulator: ``first``, then both brake."""
        run, least, actions = scene(), [], first
        for _ in range(20):
            run.env.step(actions)
            least.append(float(run.shield.barrier_values(run.snapshot()).min()))
            actions = {"agent_0": BRAKE, "agent_1": BRAKE}
        return least

    both = least_barrier({"agent_0": LANE_LEFT, "agent_1": LANE_RIGHT})
    assert min(both[:2]) >= 0, both  # nothing shows in the first steps
    assert min(both) < 0, both  # braking from there does not save it
    assert min(least_barrier({"agent_0": LANE_LEFT, "agent_1": KEEP})) >= 0  # either alone is safe
    assert min(least_barrier({"agent_0": KEEP, "agent_1": LANE_RIGHT})) >= 0


@pytest.mark.parametrize("factory", [traffic_jam.parallel_env, traffic_jam.expansion_parallel_env])
def test_the_compiled_look_ahead_gives_the_masks_of_the_step_by_step_one(factory, monkeypatch):
    """The look ahead in one compiled call per check (``model.lookahead``: the rollout, the
    signals and the barriers' program in the same loops) against the look ahead through
    ``model.rollout`` and ``Shield.barrier_values`` a few steps at a time: the same masks and
    fallbacks, batched over 4 envs, on scenes of random shielded play (lane changes under way
    in most of them), with rows that the look ahead refuses."""
    envs = [factory(shield=True) for _ in range(4)]
    shield = envs[0].shield
    program = shield.lookahead_program
    assert program is not None
    assert set(program.slots) == set(shield.model.lookahead_signals)
    verdicts = []
    compiled = shield_kernels.lookahead_ok

    def counted(*args):
        verdicts.append(compiled(*args))
        return verdicts[-1]

    monkeypatch.setattr(shield_kernels, "lookahead_ok", counted)
    rng = np.random.default_rng(11)
    observations = [env.reset(seed=30 + i)[0] for i, env in enumerate(envs)]
    for _ in range(40):
        if not all(env.agents for env in envs):
            break
        snapshots = [env.env.snapshot() for env in envs]
        shield.lookahead_program = None
        expected, expected_fallbacks = shield.mask_batch(snapshots)
        shield.lookahead_program = program
        masks, fallbacks = shield.mask_batch(snapshots)
        np.testing.assert_array_equal(masks, expected)
        np.testing.assert_array_equal(fallbacks, expected_fallbacks)
        for i, env in enumerate(envs):
            observations[i], *_ = env.step(
                {a: int(rng.choice(np.flatnonzero(observations[i][a]["action_mask"]))) for a in env.agents}
            )
    refused = int(sum((~v).sum() for v in verdicts))
    assert refused > 0
    assert sum(v.size for v in verdicts) > refused  # it refused some rows, not all


@pytest.mark.parametrize("field", ["heading", "speed", "target_speed", "target_lane", "y", "crashed"])
def test_rows_that_differ_in_one_agent_field_do_not_share_its_look_ahead(field):
    """``TrafficJamModel.lookahead`` steps each distinct (agent, start) once for all rows that
    share it: rows whose deciding agent differs only in ``field`` (x the same) must each get their own
    path, the signals and steps of each half of the batch looked ahead alone."""
    env = traffic_jam.parallel_env()
    model = env.scenario_model()
    env.reset(seed=3)
    for _ in range(6):
        env.step(dict.fromkeys(env.agents, LANE_LEFT))  # lane changes under way: the look ahead rolls
    rows = model.select(model.stack([env.snapshot()]), (np.zeros(4, int),))
    (agent,) = np.flatnonzero(model.active_agents(rows)[0])[:1]  # on the road, not crashed
    changed = {
        name: getattr(rows, name).copy()
        for name in ("position", "heading", "speed", "target_speed", "target_lane", "crashed")
    }
    if field == "y":
        changed["position"][:, agent, 1] += 2.0
    elif field == "target_lane":
        changed["target_lane"][:, agent] = (changed["target_lane"][:, agent] + 1) % model.lanes_count
    elif field == "crashed":
        changed["crashed"][:, agent] = ~changed["crashed"][:, agent]
    else:
        changed[field][:, agent] += {"heading": 0.05, "speed": 1.0, "target_speed": 2.0}[field]
    other = rows.replace(**changed)
    both = (
        model.stack_rows([rows, other])
        if hasattr(model, "stack_rows")
        else rows.replace(
            **{
                name: np.concatenate([getattr(rows, name), getattr(other, name)])
                for name in model.STACKED
                if name != "wait"
            },
            wait=np.concatenate([rows.wait, other.wait]),
        )
    )
    # keeping lane and speed (not braking, which sets every target speed to 0): every field counts
    signals, steps = model.lookahead(both, KEEP, model.lookahead_steps)
    for half, scenes in enumerate((rows, other)):
        alone_signals, alone_steps = model.lookahead(scenes, KEEP, model.lookahead_steps)
        np.testing.assert_array_equal(steps[4 * half : 4 * half + 4], alone_steps)
        for m, taken in enumerate(alone_steps):
            np.testing.assert_array_equal(signals[4 * half + m, :taken], alone_signals[m, :taken])
    assert steps[0] != steps[4] or not np.array_equal(signals[0, : steps[0]], signals[4, : steps[4]])  # it counts
