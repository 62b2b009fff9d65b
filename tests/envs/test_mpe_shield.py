"""The particle shield: its model against mpe2's own step, the backups' geometry (the coasting
capsules; the braking paths and their hulls), the guarantee for both backups (no collision from
a safe state, whatever the certified actions; the backup always certified), 200 random episodes."""

from __future__ import annotations

import tempfile

import numpy as np
import pytest
import yaml
from hypothesis import example, given, settings
from hypothesis import strategies as st
from mpe2 import simple_spread_v4
from scipy.optimize import linprog

from envs.mpe import kernels, simple_coordination2, simple_spread2
from envs.mpe.expert import expert_policy
from envs.mpe.model import (
    GAP_SIGNALS,
    STAY,
    MPEModel,
    dividing_lines,
    nearest_agent_distance,
    spec_with_backup,
)
from envs.scenarios import get_scenario
from envs.shielded import ShieldedParallelEnv
from stlmarl.shield import Shield
from stlmarl.stl import STLError, load_spec

D_SAFE = load_spec(get_scenario("simple_spread2").spec_path).constants["D_safe"]
BACKUPS = pytest.mark.parametrize("backup", ["brake", "coast"])
_FOLDER = tempfile.TemporaryDirectory()  # the coasting twins of the shipped (braking) specs


def spec_file(module, backup: str) -> str:
    """``module``'s spec file with the given backup: the shipped one brakes."""
    shipped = get_scenario(module.__name__.split(".")[-1]).spec_path
    return str(shipped if backup == "brake" else spec_with_backup(shipped, backup, _FOLDER.name))


def model(n: int, backup: str = "brake") -> MPEModel:
    return simple_spread2.parallel_env(N=n, spec=spec_file(simple_spread2, backup)).scenario_model()


def shield_for(mpe: MPEModel) -> Shield:
    return Shield(load_spec(spec_file(simple_spread2, mpe.backup)), mpe)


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


def _greedy_brake(mpe: MPEModel, velocity: np.ndarray) -> int:
    """The push that leaves the least speed, by brute force over mpe2's five actions."""
    after = [velocity * (1 - mpe.damping) + mpe.forces[a] / mpe.mass * mpe.dt for a in range(5)]
    return int(np.argmin([v @ v for v in after]))


def _path(position, velocity, mpe: MPEModel) -> np.ndarray:
    out = np.empty((kernels.MAX_PATH, 2))
    count = kernels.braking_path(*position, *velocity, *mpe.braking, out)
    return out[:count].copy()


def _in_hull(point: np.ndarray, vertices: np.ndarray) -> bool:
    """Whether ``point`` is a convex combination of ``vertices`` (a feasibility LP)."""
    k = len(vertices)
    equalities = np.vstack([vertices.T, np.ones(k)])
    found = linprog(np.zeros(k), A_eq=equalities, b_eq=[*point, 1.0], bounds=[(0, None)] * k, method="highs")
    return found.status == 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=4, max_size=4))
def test_the_braking_path_is_mpe2s_own_step_under_the_fastest_braking(values):
    """One agent alone (no contact): stepping the model with the brute-force fastest-braking push
    passes, from the next step on, through the path's vertices until staying is best, then
    coasts on its last segment; the path from the next state lies in this one's hull; it reaches
    no farther ahead than the coasting capsule."""
    mpe = model(1)
    position, velocity = np.array(values[:2]), np.array(values[2:])
    path = _path(position, velocity, mpe)
    snap = mpe.snapshot(position[None], velocity[None])
    visited = []
    for _ in range(200):
        action = _greedy_brake(mpe, snap.velocity[0])
        assert mpe.backup_actions(snap)[0] == action
        nxt = mpe.predict(snap, np.array([[action]]))
        if action == STAY:  # coasting from here: the next position is on the last segment
            break
        snap = mpe.snapshot(nxt.position[0], nxt.velocity[0])
        visited.append(snap.position[0])
    braked = np.array(visited).reshape(-1, 2)
    np.testing.assert_allclose(path[: len(braked)], braked, atol=1e-12)  # the next position first
    start, end = (braked[-1] if len(braked) else nxt.position[0, 0]), snap.position[0] + mpe.coast * snap.velocity[0]
    np.testing.assert_allclose(path[-1], end, atol=1e-12)
    np.testing.assert_allclose(path[len(braked) - 1 if len(braked) else 0], start, atol=1e-12)
    after = mpe.predict(mpe.snapshot(position[None], velocity[None]), np.array([[_greedy_brake(mpe, velocity)]]))
    for vertex in _path(after.position[0, 0], after.velocity[0, 0], mpe):  # the tail: inside the hull
        assert _in_hull(vertex, path), (vertex, path)
    direction = velocity / max(np.linalg.norm(velocity), 1e-300)
    assert ((path - position) @ direction).max() <= mpe.coast * np.linalg.norm(velocity) + 1e-12


def _brute_hull_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Least distance between every chord of ``a``'s points and every chord of ``b``'s: the
    hulls' distance where they are apart (the hull edges are chords, the other chords inside)."""
    chords = lambda p: [(p[i], p[j]) for i in range(len(p)) for j in range(i, len(p))]  # noqa: E731
    return min(_brute_segment_distance(*ca, *cb, k=201) for ca in chords(a) for cb in chords(b))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=8, max_size=8))
def test_braking_hull_distance_and_dividing_line(values):
    mpe = model(2)
    position = np.array(values[:4]).reshape(2, 2)
    velocity = np.array(values[4:]).reshape(2, 2) * 3.0
    gaps, normals, offsets = kernels.braking_lines(position, velocity, *mpe.braking)
    paths = [_path(position[i], velocity[i], mpe) for i in range(2)]
    assert gaps[0, 1] == gaps[1, 0]
    following = position + velocity * mpe.dt  # each hull holds its agent's next position
    assert gaps[0, 1] <= np.linalg.norm(following[0] - following[1]) + 1e-12
    if gaps[0, 1] > 1e-9:
        assert gaps[0, 1] == pytest.approx(_brute_hull_distance(*paths), abs=5e-3)
        assert gaps[0, 1] <= _brute_hull_distance(*paths) + 1e-9
        n, m = normals[0, 1], offsets[0, 1]  # the line separates the hulls, each at half the gap
        assert np.linalg.norm(n) == pytest.approx(1.0)
        assert (paths[0] @ n).max() == pytest.approx(m - gaps[0, 1] / 2, abs=1e-7)
        assert (paths[1] @ n).min() == pytest.approx(m + gaps[0, 1] / 2, abs=1e-7)
        assert offsets[1, 0] == pytest.approx(-m)


def test_a_braking_hull_that_holds_another_agent_is_no_gap():
    mpe = model(2)
    # agent 0 brakes diagonally from terminal speed; agent 1 stands inside its hull, off its path
    path = _path(np.zeros(2), np.array([2.0, 2.0]), mpe)
    inside = path.mean(axis=0)
    gaps, _, _ = kernels.braking_lines(np.array([[0.0, 0.0], inside]), np.array([[2.0, 2.0], [0.0, 0.0]]), *mpe.braking)
    assert gaps[0, 1] == 0.0


def random_safe_scene(rng: np.random.Generator, n: int, mpe: MPEModel):
    """Agents in [-1, 1]^2 with velocities up to terminal speed, every backup gap >= D_safe and
    every pair D_safe apart now (what the shield's last step left: the braking hulls start at
    the next positions)."""
    while True:
        position = rng.uniform(-1, 1, (n, 2))
        velocity = rng.uniform(-2, 2, (n, 2))
        snap = mpe.snapshot(position, velocity)
        if mpe.gap(snap).min() >= D_SAFE and nearest_agent_distance(position).min() >= D_SAFE:
            return snap


def _backups_stay_apart(mpe: MPEModel, snap, steps: int = 30) -> float:
    """Every agent follows its backup (brute force for braking) for ``steps`` steps, contact
    forces included: the least centre distance on the way."""
    least = np.inf
    for _ in range(steps):
        actions = mpe.backup_actions(snap)
        if mpe.backup == "brake":
            assert actions.tolist() == [_greedy_brake(mpe, v) for v in snap.velocity]
        after = mpe.predict(snap, actions[None])
        snap = mpe.snapshot(after.position[0], after.velocity[0])
        least = min(least, float(nearest_agent_distance(snap.position).min()))
    return least


@BACKUPS
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.sampled_from([2, 3, 4]))
def test_certified_actions_keep_every_pair_apart(backup, seed, n):
    """From a safe scene, every agent has a certified action (no fallback), its backup action is
    one, and any joint action of certified actions leads to a scene whose gaps are >= D_safe, from
    which the agents, all on their backups, stay D_safe apart (mpe2's dynamics, not the paths)."""
    rng = np.random.default_rng(seed)
    mpe = model(n, backup)
    shield = shield_for(mpe)
    snap = random_safe_scene(rng, n, mpe)
    own = mpe.gap(snap)
    gaps, _ = mpe.scene(snap.position, snap.velocity)
    assert np.allclose(own, gaps.min(axis=1))  # in a scene's own lines: the true gap
    # the capsules start at the agents; the braking hulls at their next positions
    ahead = snap.position + (snap.velocity * mpe.dt if backup == "brake" else 0.0)
    assert np.all(own <= nearest_agent_distance(ahead) + 1e-12)
    mask = shield.mask(snap)
    assert not shield.fell_back.any()
    assert mask[np.arange(n), mpe.backup_actions(snap)].all()
    for k in range(20):
        joint = np.array([rng.choice(np.flatnonzero(row)) for row in mask])
        after = mpe.predict(snap, joint[None])
        nxt = mpe.snapshot(after.position[0], after.velocity[0])
        assert mpe.gap(nxt).min() >= D_SAFE - 1e-9
        assert nearest_agent_distance(nxt.position).min() >= D_SAFE - 1e-9
        if k < 5:  # then everyone on their backups: at rest within about 20 steps
            assert _backups_stay_apart(mpe, nxt, steps=20) >= D_SAFE - 1e-6


def test_the_braking_backup_forbids_less_than_coasting():
    """The same scenes: a braking path reaches less far ahead than the capsule, but its axis
    pushes let it drift sideways (a push brakes one axis at a time), so a pair's braking gap can
    be the smaller one (here in about a fifth of the pairs); the braking gaps are larger on
    average and in most pairs, and the braking shield allows more actions."""
    rng = np.random.default_rng(7)
    brake, coast = model(3, "brake"), model(3, "coast")
    allowed, difference = {"brake": 0, "coast": 0}, []
    for _ in range(200):
        position, velocity = rng.uniform(-1, 1, (3, 2)), rng.uniform(-2, 2, (3, 2))
        by_brake, by_coast = brake.scene(position, velocity)[0], coast.scene(position, velocity)[0]
        upper = np.triu_indices(3, 1)
        difference += list(by_brake[upper] - by_coast[upper])
        if by_coast.min() >= D_SAFE:
            allowed["brake"] += int(shield_for(brake).mask(brake.snapshot(position, velocity)).sum())
            allowed["coast"] += int(shield_for(coast).mask(coast.snapshot(position, velocity)).sum())
    difference = np.array(difference)
    assert np.mean(difference >= -1e-12) > 0.7
    assert difference.mean() > 0.05
    assert allowed["brake"] > allowed["coast"] > 0


@pytest.mark.parametrize(("backup", "other"), [("brake", 0.55), ("coast", 0.75)])
def test_the_shield_removes_actions_toward_a_near_agent(backup, other):
    mpe = model(2, backup)
    # agent 0 moves right toward agent 1 at rest, their backups 0.35 apart: pushing on (right)
    # must go, braking (left) and staying stay
    snap = mpe.snapshot(np.array([[0.0, 0.0], [other, 0.0]]), np.array([[1.0, 0.0], [0.0, 0.0]]))
    assert mpe.gap(snap)[0] == pytest.approx(0.35)
    mask = shield_for(mpe).mask(snap)
    assert not mask[0, 2]
    assert mask[0, 1]
    assert mask[0, STAY]
    # agent 1, at rest on the other side of the 0.35 gap: pushing left toward agent 0 would take
    # more than its half of it; standing or moving away is allowed
    assert mask[1].tolist() == [True, False, True, True, True]


def shielded_episodes(
    module, n: int, policy: str, episodes: int, *, shield: bool = True, backup: str = "brake"
) -> dict[str, float]:
    """Episodes of ``policy`` (``random`` over the allowed actions, or the scripted ``expert``)
    on seeds ``0..episodes-1``: episodes with a collision, collision agent-steps, fallbacks, and
    the least distance between two agents' centres after any step (the barrier's, D_safe)."""
    env = module.parallel_env(N=n, shield=shield, spec=spec_file(module, backup))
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


@BACKUPS
@MODULES
@pytest.mark.parametrize("n", [3, 4])
def test_random_policy_under_the_shield_never_collides(module, n, backup):
    """The issue's target: 200 fixed-seed episodes, 0 collisions, no fallback, and every pair at
    least D_safe apart after every step (a shield that let each agent take the whole gap between
    two agents, not its half, keeps them from touching but not D_safe apart); unshielded, the
    same policy collides in many of them (so this test can fail)."""
    r = shielded_episodes(module, n, "random", episodes=200, backup=backup)
    assert (r["with_collision"], r["collision_steps"], r["fallbacks"]) == (0, 0, 0), r
    assert r["least_distance"] >= D_SAFE - 1e-9, r
    if backup == "brake":
        assert shielded_episodes(module, n, "random", episodes=40, shield=False)["with_collision"] >= 8


@BACKUPS
@MODULES
def test_the_expert_under_the_shield_keeps_the_invariant(module, backup):
    """The scripted expert heads for its landmarks, so agents meet near them: under the shield,
    200 seeds, no collision, no fallback (every state it reaches is safe), every pair at least
    D_safe apart after every step."""
    r = shielded_episodes(module, 3, "expert", episodes=200, backup=backup)
    assert (r["with_collision"], r["collision_steps"], r["fallbacks"]) == (0, 0, 0), r
    assert r["least_distance"] >= D_SAFE - 1e-9, r


@BACKUPS
def test_a_masked_action_sent_anyway_is_replaced(backup):
    env = simple_coordination2.parallel_env(N=2, shield=True, spec=spec_file(simple_coordination2, backup))
    env.reset(seed=0)
    raw = env.env.unwrapped
    world = raw.world
    world.agents[0].state.p_pos, world.agents[0].state.p_vel = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    world.agents[1].state.p_pos = np.array([0.55 if backup == "brake" else 0.75, 0.0])
    world.agents[1].state.p_vel = np.zeros(2)
    raw.scenario.refresh(world)
    env._update_mask()
    assert not env._mask[0, 2]
    _, _, _, _, infos = env.step({"agent_0": 2, "agent_1": 0})
    assert infos["agent_0"]["shield"]["overridden"]
    assert not infos["agent_1"]["shield"]["overridden"]
    assert infos["agent_0"]["stl_signals"][GAP_SIGNALS[backup]] >= D_SAFE


def test_no_corrections_for_particles():
    env, spec = simple_spread2.parallel_env(), get_scenario("simple_spread2").spec_path
    with pytest.raises(ValueError, match="correction"):
        ShieldedParallelEnv(env, spec, correction=True)


@BACKUPS
def test_batched_masks_equal_one_by_one(backup):
    mpe = model(3, backup)
    shield = shield_for(mpe)
    rng = np.random.default_rng(5)
    snaps = [random_safe_scene(rng, 3, mpe) for _ in range(6)]
    crowded = mpe.snapshot(
        np.array([[0.0, 0.0], [0.55, 0.0], [0.0, 0.6]]), np.array([[1.0, 0.0], [0.0, 0.0], [0.0, -1.0]])
    )
    snaps.append(crowded)  # agents closing in: actions are masked
    masks, fell_back = shield.mask_batch(snaps)
    for k, snap in enumerate(snaps):
        assert np.array_equal(masks[k], shield.mask(snap))
    assert not fell_back.any()
    assert (~masks[-1]).sum() >= 2  # the comparison is not all-True against all-True


def test_the_spec_says_which_backup_and_a_mismatch_is_named(tmp_path):
    shipped = get_scenario("simple_coordination2").spec_path
    assert load_spec(shipped).shield["backup"] == "brake"
    assert simple_coordination2.parallel_env().scenario_model().backup == "brake"
    coast = spec_with_backup(shipped, "coast", tmp_path)
    assert simple_coordination2.parallel_env(spec=str(coast)).scenario_model().backup == "coast"
    data = yaml.safe_load(coast.read_text())
    del data["shield"]["backup"]  # the default is brake, and the formula reads coast_gap
    (tmp_path / "mixed.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(
        STLError, match=r"shield.backup is 'brake' \(the default\), whose barrier signal is 'brake_gap'"
    ):
        simple_coordination2.parallel_env(spec=str(tmp_path / "mixed.yaml"))
    data["shield"]["backup"] = "skid"
    (tmp_path / "skid.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(STLError, match=r"shield.backup: .*'brake' or 'coast'|shield.backup: .*skid"):
        load_spec(tmp_path / "skid.yaml")
    traffic = get_scenario("traffic_jam")
    coasting_cars = load_spec({**yaml.safe_load(traffic.spec_path.read_text()), "shield": {"backup": "coast"}})
    with pytest.raises(STLError, match="falls back on 'brake' only"):  # Traffic-jam brakes only
        Shield(coasting_cars, traffic.make_env().scenario_model())
