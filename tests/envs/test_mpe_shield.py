"""The particle shield: its model against mpe2's own step, the coast-gap geometry, the
guarantee (no collision from a safe state, whatever the certified actions), 200 random episodes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from mpe2 import simple_spread_v4

from envs.mpe import simple_coordination2, simple_spread2
from envs.mpe.expert import expert_policy
from envs.mpe.model import STAY, MPEModel, coast_gap, dividing_lines, nearest_agent_distance
from envs.scenarios import get_scenario
from envs.shielded import ShieldedParallelEnv
from stlmarl.shield import Shield
from stlmarl.stl import load_spec

D_SAFE = load_spec(get_scenario("simple_spread2").spec_path).constants["D_safe"]

SPEC = load_spec(get_scenario("simple_spread2").spec_path)


def model(n: int) -> MPEModel:
    return simple_spread2.parallel_env(N=n).scenario_model()


def test_prediction_is_mpe2s_own_step_with_contact_forces():
    """mpe2's stock simple_spread world (its World.step, untouched) against the model, from
    scenes with touching agents (contact forces) and every action."""
    rng = np.random.default_rng(0)
    for n in (2, 3, 4):
        stock = simple_spread_v4.raw_env(N=n)
        stock.reset(seed=0)
        world = stock.world
        mpe = model(n)
        for _ in range(20):
            position = rng.uniform(-0.3, 0.3, (n, 2))  # close: agents of radius 0.15 overlap
            velocity = rng.uniform(-2, 2, (n, 2))
            actions = rng.integers(0, 5, n)
            for agent, p, v in zip(world.agents, position, velocity, strict=True):
                agent.state.p_pos, agent.state.p_vel = p.copy(), v.copy()
            for agent, a in zip(world.agents, actions, strict=True):
                stock._set_action([int(a)], agent, stock.action_spaces[agent.name])
            world.step()
            predicted = mpe.predict(mpe.snapshot(position, velocity), actions[None])
            assert np.abs(predicted.position[0] - [a.state.p_pos for a in world.agents]).max() < 1e-9
            assert np.abs(predicted.velocity[0] - [a.state.p_vel for a in world.agents]).max() < 1e-9
            assert np.abs(velocity * 0.75 - predicted.velocity[0]).max() > 0.05  # the actions mattered


def test_our_world_steps_as_mpe2s():
    env = simple_coordination2.parallel_env(N=3)
    env.reset(seed=3)
    raw = env.unwrapped
    mpe = raw.scenario_model()
    rng = np.random.default_rng(1)
    for _ in range(25):
        position, velocity, _, _ = raw.world.positions()
        actions = rng.integers(0, 5, 3)
        env.step({f"agent_{i}": int(a) for i, a in enumerate(actions)})
        predicted = mpe.predict(mpe.snapshot(position, velocity), actions[None])
        after, after_v, _, _ = raw.world.positions()
        assert np.abs(predicted.position[0] - after).max() < 1e-9
        assert np.abs(predicted.velocity[0] - after_v).max() < 1e-9


def _brute_segment_distance(a0, a1, b0, b1, k: int = 801) -> float:
    t = np.linspace(0, 1, k)[:, None]
    a, b = a0 + t * (a1 - a0), b0 + t * (b1 - b0)
    return float(np.linalg.norm(a[:, None] - b[None], axis=-1).min())


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=8, max_size=8), st.booleans())
@example([0.0, -1.0, 0.0, 0.0, 1.0, 1e-09, 0.0, 0.0], False)  # found by hypothesis: a tie (below)
def test_capsule_distance_and_dividing_line(values, degenerate):
    position = np.array(values[:4]).reshape(2, 2)
    velocity = np.array(values[4:]).reshape(2, 2) * (0.0 if degenerate else 4.0)
    coast = 0.4
    gaps, normals, offsets = dividing_lines(position, velocity, coast)
    ends = position + coast * velocity
    brute = _brute_segment_distance(position[0], ends[0], position[1], ends[1])
    assert gaps[0, 1] == gaps[1, 0]
    assert gaps[0, 1] <= brute + 1e-12
    assert gaps[0, 1] >= brute - 5e-3
    assert gaps[0, 1] <= np.linalg.norm(position[0] - position[1]) + 1e-12  # capsules start at the agents
    if gaps[0, 1] > 1e-9:  # the line separates the capsules, each at half the gap
        # up to rounding: where two candidate pairs of closest points tie to the last bit (the
        # @example: an end point and a foot of perpendicular), the normal may be sqrt(eps) ~ 1e-8
        # rad off the exact one, moving the far end of a 1.6-long capsule by ~2e-8
        n, m = normals[0, 1], offsets[0, 1]
        assert np.linalg.norm(n) == pytest.approx(1.0)
        assert np.allclose(normals[1, 0], -n)
        assert offsets[1, 0] == pytest.approx(-m)
        assert max(position[0] @ n, ends[0] @ n) == pytest.approx(m - gaps[0, 1] / 2, abs=1e-7)
        assert min(position[1] @ n, ends[1] @ n) == pytest.approx(m + gaps[0, 1] / 2, abs=1e-7)


def random_safe_scene(rng: np.random.Generator, n: int, mpe: MPEModel):
    """Agents in [-1, 1]^2 with velocities up to terminal speed, every coast gap >= D_safe."""
    while True:
        position = rng.uniform(-1, 1, (n, 2))
        velocity = rng.uniform(-2, 2, (n, 2))
        snap = mpe.snapshot(position, velocity)
        if coast_gap(snap, mpe.coast).min() >= D_SAFE:
            return snap


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([2, 3, 4]))
def test_certified_actions_keep_every_pair_apart(seed, n):
    """From a safe scene, every agent has a certified action (no fallback), staying is one, and
    any joint action of certified actions leads to a scene whose coast gaps are >= D_safe."""
    rng = np.random.default_rng(seed)
    mpe = model(n)
    shield = Shield(SPEC, mpe)
    snap = random_safe_scene(rng, n, mpe)
    own = coast_gap(snap, mpe.coast)
    gaps, _, _ = dividing_lines(snap.position, snap.velocity, mpe.coast)
    assert np.allclose(own, gaps.min(axis=1))  # in a scene's own lines: the true gap
    assert np.all(own <= nearest_agent_distance(snap.position) + 1e-12)
    mask = shield.mask(snap)
    assert not shield.fell_back.any()
    assert mask[:, STAY].all()
    for _ in range(20):
        joint = np.array([rng.choice(np.flatnonzero(row)) for row in mask])
        after = mpe.predict(snap, joint[None])
        nxt = mpe.snapshot(after.position[0], after.velocity[0])
        assert coast_gap(nxt, mpe.coast).min() >= D_SAFE - 1e-9
        assert nearest_agent_distance(nxt.position).min() >= D_SAFE - 1e-9


def test_the_shield_removes_actions_toward_a_near_agent():
    mpe = model(2)
    # agent 0 moves right toward agent 1 at rest: pushing on (right) must go, braking (left) stays
    snap = mpe.snapshot(np.array([[0.0, 0.0], [0.75, 0.0]]), np.array([[1.0, 0.0], [0.0, 0.0]]))
    assert coast_gap(snap, mpe.coast)[0] == pytest.approx(0.35)
    mask = Shield(SPEC, mpe).mask(snap)
    assert not mask[0, 2]
    assert mask[0, 1]
    assert mask[0, STAY]
    # agent 1, at rest on the other side of the 0.35 gap: pushing left toward agent 0 would take
    # more than its half of it; standing or moving away is allowed
    assert mask[1].tolist() == [True, False, True, True, True]


def shielded_episodes(module, n: int, policy: str, episodes: int, shield: bool = True) -> dict[str, float]:
    """Episodes of ``policy`` (``random`` over the allowed actions, or the scripted ``expert``)
    on seeds ``0..episodes-1``: episodes with a collision, collision agent-steps, fallbacks, and
    the least distance between two agents' centres after any step (the barrier's, D_safe)."""
    env = module.parallel_env(N=n, shield=shield)
    rng = np.random.default_rng(n)
    expert = expert_policy(env) if policy == "expert" else None
    out = {"with_collision": 0, "collision_steps": 0, "fallbacks": 0, "least_distance": np.inf}
    for k in range(episodes):
        observations, _ = env.reset(seed=k)
        collided = False
        while env.agents:
            if expert is not None:
                actions = expert(observations)
            else:
                actions = {}
                for agent in env.agents:
                    allowed = np.flatnonzero(observations[agent]["action_mask"]) if shield else np.arange(5)
                    actions[agent] = int(rng.choice(allowed))
            observations, _, _, _, infos = env.step(actions)
            hits = sum(info["collision"] for info in infos.values())
            out["collision_steps"] += hits
            collided |= hits > 0
            out["fallbacks"] += sum(info["shield"]["fallback"] for info in infos.values()) if shield else 0
            least = float(nearest_agent_distance(env.snapshot().position).min())
            out["least_distance"] = min(out["least_distance"], least)
        out["with_collision"] += collided
    return out


MODULES = pytest.mark.parametrize(
    "module", [simple_coordination2, simple_spread2], ids=lambda m: m.__name__.split(".")[-1]
)


@MODULES
@pytest.mark.parametrize("n", [3, 4])
def test_random_policy_under_the_shield_never_collides(module, n):
    """The issue's target: 200 fixed-seed episodes, 0 collisions, no fallback, and every pair at
    least D_safe apart after every step (a shield that let each agent take the whole gap between
    two agents, not its half, keeps them from touching but not D_safe apart); unshielded, the
    same policy collides in many of them (so this test can fail)."""
    r = shielded_episodes(module, n, "random", episodes=200)
    assert (r["with_collision"], r["collision_steps"], r["fallbacks"]) == (0, 0, 0), r
    assert r["least_distance"] >= D_SAFE - 1e-9, r
    assert shielded_episodes(module, n, "random", episodes=40, shield=False)["with_collision"] >= 8


@MODULES
def test_the_expert_under_the_shield_keeps_the_invariant(module):
    """The scripted expert heads for its landmarks, so agents meet near them: under the shield,
    200 seeds, no collision, no fallback (every state it reaches is safe), every pair at least
    D_safe apart after every step."""
    r = shielded_episodes(module, 3, "expert", episodes=200)
    assert (r["with_collision"], r["collision_steps"], r["fallbacks"]) == (0, 0, 0), r
    assert r["least_distance"] >= D_SAFE - 1e-9, r


def test_a_masked_action_sent_anyway_is_replaced():
    env = simple_coordination2.parallel_env(N=2, shield=True)
    env.reset(seed=0)
    raw = env.env.unwrapped
    world = raw.world
    world.agents[0].state.p_pos, world.agents[0].state.p_vel = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    world.agents[1].state.p_pos, world.agents[1].state.p_vel = np.array([0.75, 0.0]), np.zeros(2)
    raw.scenario.refresh(world)
    env._update_mask()
    assert not env._mask[0, 2]
    _, _, _, _, infos = env.step({"agent_0": 2, "agent_1": 0})
    assert infos["agent_0"]["shield"]["overridden"]
    assert not infos["agent_1"]["shield"]["overridden"]
    assert infos["agent_0"]["stl_signals"]["coast_gap"] >= D_SAFE


def test_no_corrections_for_particles():
    env, spec = simple_spread2.parallel_env(), get_scenario("simple_spread2").spec_path
    with pytest.raises(ValueError, match="correction"):
        ShieldedParallelEnv(env, spec, correction=True)


def test_batched_masks_equal_one_by_one():
    mpe = model(3)
    shield = Shield(SPEC, mpe)
    rng = np.random.default_rng(5)
    snaps = [random_safe_scene(rng, 3, mpe) for _ in range(6)]
    crowded = mpe.snapshot(
        np.array([[0.0, 0.0], [0.75, 0.0], [0.0, 0.8]]), np.array([[1.0, 0.0], [0.0, 0.0], [0.0, -1.0]])
    )
    snaps.append(crowded)  # agents closing in: actions are masked
    masks, fell_back = shield.mask_batch(snaps)
    for k, snap in enumerate(snaps):
        assert np.array_equal(masks[k], shield.mask(snap))
    assert not fell_back.any()
    assert (~masks[-1]).sum() >= 2  # the comparison is not all-True against all-True
