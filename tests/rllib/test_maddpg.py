"""MADDPG: the join by env step, the replay, the critic target, the split of the gradients, the
target networks, and the shield's mask in sampling and in the actor's update."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from ray.rllib.env.multi_agent_episode import MultiAgentEpisode

from stlmarl.rllib.joint_replay import JointReplayBuffer, joint_steps
from stlmarl.rllib.maddpg import ACTOR_LOSS, CRITIC_LOSS, Q_MEAN, MADDPGConfig, critic_target, maddpg_losses
from stlmarl.rllib.maddpg_module import MADDPGModule

AGENTS = ["a0", "a1", "a2"]
N_ACTIONS = 5


def _obs(t: int, n: int, mask: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Agent ``n``'s observation at env step ``t``: both numbers readable back from it."""
    return {
        "observation": np.array([t, n], np.float32),
        "state": np.array([t, 0.5 * t, n, 1.0], np.float32),
        "action_mask": np.ones(N_ACTIONS, np.float32) if mask is None else mask,
    }


def _action(t: int, n: int) -> int:
    """The action agent ``n`` takes at env step ``t``: different for every agent at every step,
    so a join off by one step or one agent shows."""
    return (t + 2 * n) % N_ACTIONS


def _episode(steps: int = 6, *, leaves: tuple[str, int] = ("a2", 3), cut_at: int = 4) -> list[MultiAgentEpisode]:
    """Two chunks of one episode (cut after ``cut_at`` env steps, as env runners cut them, with a
    one-step lookback); agent ``leaves[0]`` terminates at env step ``leaves[1]`` (1-based)."""
    episode = MultiAgentEpisode()
    episode.add_env_reset(observations={a: _obs(0, n) for n, a in enumerate(AGENTS)}, infos={a: {} for a in AGENTS})
    live, chunks = list(AGENTS), []
    for t in range(1, steps + 1):
        terminated = {a: (a, t) == leaves for a in live}
        episode.add_env_step(
            observations={a: _obs(t, AGENTS.index(a)) for a in live},
            actions={a: _action(t - 1, AGENTS.index(a)) for a in live},
            rewards={a: 10.0 * t + AGENTS.index(a) for a in live},
            infos={a: {} for a in live},
            terminateds={**terminated, "__all__": False},
            truncateds=dict.fromkeys(live, t == steps) | {"__all__": t == steps},
        )
        live = [a for a in live if not terminated[a]]
        if t == cut_at:
            chunks.append(episode)
            episode = episode.cut(len_lookback_buffer=1)
    chunks.append(episode)
    for chunk in chunks:
        chunk.to_numpy()
    return chunks


def test_joint_steps_join_every_agent_by_env_step():
    first, second = _episode()
    steps = joint_steps(first, AGENTS, N_ACTIONS)
    k, n = np.meshgrid(np.arange(4), np.arange(3), indexing="ij")
    present = ~((n == 2) & (k == 3))  # a2 terminated in its third step (env step 2)
    np.testing.assert_array_equal(steps["acted"], present)
    np.testing.assert_array_equal(steps["action"], np.where(present, _action(k, n), 0))
    np.testing.assert_array_equal(steps["obs"][..., 0], np.where(present, k, 0))  # seen before acting
    np.testing.assert_array_equal(steps["obs"][..., 1], np.where(present, n, 0))
    np.testing.assert_array_equal(steps["next_obs"][..., 0], np.where(present, k + 1, 0))
    np.testing.assert_array_equal(steps["reward"], np.where(present, 10.0 * (k + 1) + n, 0))
    np.testing.assert_array_equal(steps["terminated"], (n == 2) & (k == 2))
    np.testing.assert_array_equal(steps["next_present"], present & ~((n == 2) & (k == 2)))
    np.testing.assert_array_equal(steps["state"][..., 2], np.where(present, n, 0))

    # the second chunk starts at env step 4, with a lookback step; a2 is gone
    later = joint_steps(second, AGENTS, N_ACTIONS)
    assert later["acted"].tolist() == [[True, True, False]] * 2
    assert later["action"][:, :2].tolist() == [[_action(4, 0), _action(4, 1)], [_action(5, 0), _action(5, 1)]]
    assert later["obs"][:, :2, 0].tolist() == [[4, 4], [5, 5]]
    assert later["next_obs"][:, :2, 0].tolist() == [[5, 5], [6, 6]]
    # truncated at the end: no termination, and the agents are still there to bootstrap from
    assert not later["terminated"].any()
    assert later["next_present"][:, :2].all()
    assert later["mask"][:, 2].all()
    assert not later["next_present"][:, 2].any()


def test_an_agent_that_skips_an_env_step_is_refused():
    episode = MultiAgentEpisode()
    episode.add_env_reset(observations={a: _obs(0, n) for n, a in enumerate(AGENTS)}, infos={a: {} for a in AGENTS})
    for t, movers in ((1, AGENTS), (2, AGENTS[:2]), (3, AGENTS)):  # a2 observes nothing at env step 2
        episode.add_env_step(
            observations={a: _obs(t, AGENTS.index(a)) for a in movers},
            actions=dict.fromkeys(AGENTS if t != 3 else AGENTS[:2], 0),
            rewards=dict.fromkeys(AGENTS, 0.0),
            infos={},
        )
    episode.to_numpy()
    with pytest.raises(ValueError, match="act at every env step it is present; agent 'a2'"):
        joint_steps(episode, AGENTS, N_ACTIONS)


def test_the_buffer_gives_each_module_its_agents_rows_of_one_draw():
    buffer = JointReplayBuffer(100, AGENTS, N_ACTIONS, seed=1)
    assert buffer.add_episodes(_episode()) == 6
    per_agent = buffer.sample(64, ["m0", "m1", "m2"])
    shared = buffer.sample(64, ["s", "s", "s"])
    for _module_id, rows in {**per_agent, **shared}.items():
        t = rows["obs"][:, 0].astype(int)
        agent = rows["agent_index"]
        np.testing.assert_array_equal(rows["obs"][:, 1], agent)  # each row is its agent's own
        np.testing.assert_array_equal(rows["actions"], _action(t, agent))
        np.testing.assert_array_equal(rows["rewards"], 10.0 * (t + 1) + agent)
        # the joint action of the row's env step, every agent's (a2 gone after env step 2)
        expected = np.stack([np.eye(N_ACTIONS)[_action(t, m)] * ((m < 2) | (t < 3))[:, None] for m in range(3)], 1)
        np.testing.assert_array_equal(rows["joint_actions"], expected)
        np.testing.assert_array_equal(rows["next_obs_all"][:, :2, 0], np.stack([t + 1, t + 1], 1))
    assert set(per_agent["m2"]["obs"][:, 0]) <= {0, 1, 2}
    assert (per_agent["m0"]["agent_index"] == 0).all()
    assert set(shared["s"]["agent_index"]) == {0, 1, 2}
    # a ring: the oldest env steps go first
    small = JointReplayBuffer(3, AGENTS, N_ACTIONS)
    small.add_episodes(_episode())
    assert len(small) == 3
    assert set(small.sample(50, ["s"] * 3)["s"]["obs"][:, 0]) == {3, 4, 5}


def _module(n_obs: int = 2, n_state: int = 4, *, seed: int = 0) -> MADDPGModule:
    torch.manual_seed(seed)
    space = gym.spaces.Dict(
        {
            "observation": gym.spaces.Box(-10, 10, (n_obs,), np.float32),
            "state": gym.spaces.Box(-10, 10, (n_state,), np.float32),
            "action_mask": gym.spaces.Box(0, 1, (N_ACTIONS,), np.float32),
        }
    )
    module = MADDPGModule(
        observation_space=space,
        action_space=gym.spaces.Discrete(N_ACTIONS),
        model_config={"n_agents": 3, "actor_hidden": (8,), "critic_hidden": (8,)},
    )
    with torch.no_grad():  # targets differ from the live nets, so using the wrong one shows
        for target in (module.target_actor, module.target_critic):
            for p in target.parameters():
                p.add_(0.3 * torch.randn_like(p))
    return module


def _numpy_mlp(net: torch.nn.Sequential, x: np.ndarray) -> np.ndarray:
    """The MLP by hand: Linear, ReLU, ..., Linear."""
    layers = [m for m in net if isinstance(m, torch.nn.Linear)]
    for i, layer in enumerate(layers):
        x = x @ layer.weight.detach().numpy().T + layer.bias.detach().numpy()
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return x


def _rows(rng: np.random.Generator, batch: int = 6) -> dict[str, torch.Tensor]:
    next_mask = (rng.random((batch, 3, N_ACTIONS)) < 0.6).astype(np.float32)
    next_mask[..., 0] = 1.0  # staying is always allowed
    rows = {
        "obs": rng.normal(size=(batch, 2)),
        "mask": np.ones((batch, N_ACTIONS)),
        "state": rng.normal(size=(batch, 4)),
        "joint_actions": np.eye(N_ACTIONS)[rng.integers(N_ACTIONS, size=(batch, 3))],
        "agent_index": rng.integers(3, size=batch),
        "rewards": rng.normal(size=batch),
        "terminateds": np.array([0, 1, 0, 0, 1, 0][:batch], float),
        "next_state": rng.normal(size=(batch, 4)),
        "next_obs_all": rng.normal(size=(batch, 3, 2)),
        "next_mask_all": next_mask,
        "next_present": np.array([[1, 1, 1], [1, 0, 1], [1, 1, 0], [0, 1, 1], [1, 1, 1], [1, 1, 1]][:batch], float),
    }
    return {k: torch.as_tensor(v, dtype=torch.int64 if k == "agent_index" else torch.float32) for k, v in rows.items()}


def test_the_critic_target_is_the_hand_computed_bellman_target():
    rng = np.random.default_rng(3)
    modules = [_module(seed=s) for s in range(3)]  # one module per agent
    rows = _rows(rng)
    np_rows = {k: v.numpy() for k, v in rows.items()}
    for _i, module in enumerate(modules):
        got = critic_target(rows, module, modules, gamma=0.9).numpy()
        next_actions = np.zeros((6, 3, N_ACTIONS))
        for j, other in enumerate(modules):
            logits = _numpy_mlp(other.target_actor, np_rows["next_obs_all"][:, j])
            logits[np_rows["next_mask_all"][:, j] == 0] = -np.inf  # the shield's mask of the next step
            next_actions[:, j] = np.eye(N_ACTIONS)[logits.argmax(1)] * np_rows["next_present"][:, j, None]
        x = np.concatenate([np_rows["next_state"], next_actions.reshape(6, -1)], axis=1)
        q_next = _numpy_mlp(module.target_critic, x)[:, 0]
        expected = np_rows["rewards"] + 0.9 * (1 - np_rows["terminateds"]) * q_next
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
    # the mask matters on these rows: unmasked, some target action would differ
    unmasked = [_numpy_mlp(m.target_actor, np_rows["next_obs_all"][:, j]).argmax(1) for j, m in enumerate(modules)]
    assert any((np_rows["next_mask_all"][np.arange(6), j, a] == 0).any() for j, a in enumerate(unmasked))


def test_the_losses_critic_sees_the_whole_joint_action():
    """The critic's Q in the loss is the critic called by hand on the state and every agent's
    action (the centralized critic), and the actor's loss changes when only another agent's
    action changes: a critic fed only the agent's own action (the others' slots zeroed or
    overwritten) fails both."""
    rows = _rows(np.random.default_rng(8))
    module, config = _module(), MADDPGConfig()
    config.actor_regularization = 0.0

    def losses(rows):
        torch.manual_seed(12)  # the same Gumbel noise every time
        with torch.no_grad():
            return maddpg_losses(rows, module, [module] * 3, config)

    terms = losses(rows)
    np_rows = {k: v.numpy() for k, v in rows.items()}
    x = np.concatenate([np_rows["state"], np_rows["joint_actions"].reshape(6, -1)], axis=1)
    q_by_hand = _numpy_mlp(module.critic, x)[:, 0]
    np.testing.assert_allclose(terms[Q_MEAN].numpy(), q_by_hand, rtol=1e-5, atol=1e-6)
    y = critic_target(rows, module, [module] * 3, gamma=config.gamma).detach().numpy()
    np.testing.assert_allclose(float(terms[CRITIC_LOSS]), np.mean((q_by_hand - y) ** 2), rtol=1e-5)

    other = rows["joint_actions"].clone()  # another agent's action changes, the own one stays
    index = rows["agent_index"].numpy()
    partner = (index + 1) % 3
    other[np.arange(6), partner] = torch.roll(other[np.arange(6), partner], 1, dims=-1)
    changed = losses({**rows, "joint_actions": other})
    assert not torch.allclose(changed[Q_MEAN], terms[Q_MEAN])
    assert not torch.isclose(changed[ACTOR_LOSS], terms[ACTOR_LOSS])


def test_one_backward_pass_gives_each_optimizer_only_its_own_loss():
    rows = _rows(np.random.default_rng(4))
    module = _module()
    config = MADDPGConfig()

    def gradients(pick) -> dict[str, torch.Tensor]:
        module.zero_grad(set_to_none=True)
        torch.manual_seed(11)  # the same Gumbel noise every time
        pick(maddpg_losses(rows, module, [module] * 3, config)).backward()
        return {
            n: (p.grad.clone() if p.grad is not None else torch.zeros_like(p)) for n, p in module.named_parameters()
        }

    both = gradients(lambda terms: terms[CRITIC_LOSS] + terms[ACTOR_LOSS])
    critic_only = gradients(lambda terms: terms[CRITIC_LOSS])
    actor_only = gradients(lambda terms: terms[ACTOR_LOSS])
    for name in both:
        own = critic_only if name.startswith("critic.") else actor_only
        other = actor_only if name.startswith("critic.") else critic_only
        if name.startswith("target_"):
            assert not both[name].any()
            continue
        torch.testing.assert_close(both[name], own[name])
        assert not other[name].any(), f"{name} got a gradient from the other loss"
    assert any(actor_only[n].any() for n in actor_only if n.startswith("actor."))


def test_masked_actions_are_never_drawn_in_sampling_or_in_the_actor_update():
    module = _module()
    rng = np.random.default_rng(5)
    mask = (rng.random((400, N_ACTIONS)) < 0.5).astype(np.float32)
    mask[np.arange(400), rng.integers(N_ACTIONS, size=400)] = 1.0
    obs = {
        "observation": torch.as_tensor(rng.normal(size=(400, 2)) * 5, dtype=torch.float32),
        "state": torch.zeros(400, 4),
        "action_mask": torch.as_tensor(mask),
    }
    logits = module.forward_exploration({"obs": obs})["action_dist_inputs"]
    dist = module.get_exploration_action_dist_cls().from_logits(logits)
    drawn = torch.stack([dist.sample() for _ in range(50)])  # [50, 400]
    assert mask[np.arange(400)[None], drawn.numpy()].all()
    relaxed = torch.stack([module.relaxed_action(logits) for _ in range(50)])  # [50, 400, A] one-hot
    assert (relaxed.sum(-1) == 1).all()
    assert not (relaxed * (1 - torch.as_tensor(mask))).any()
    greedy = module.forward_inference({"obs": obs})["action_dist_inputs"].argmax(-1)
    assert mask[np.arange(400), greedy.numpy()].all()


def test_the_actor_update_relaxes_the_masked_logits():
    """An action masked on every row has probability 0 under the relaxed sample, so the actor's
    loss (without the logit regularizer) sends no gradient to its logit: the output bias of that
    action gets none, the others do."""
    rows = _rows(np.random.default_rng(6), batch=6)
    rows["mask"][:, 4] = 0.0
    module = _module()
    config = MADDPGConfig()
    config.actor_regularization = 0.0
    maddpg_losses(rows, module, [module] * 3, config)[ACTOR_LOSS].backward()
    bias_grad = module.actor[-1].bias.grad
    assert bias_grad[4] == 0.0
    assert bias_grad[:4].abs().sum() > 0


@pytest.fixture(scope="module")
def trained(ray_session):
    """A MADDPG on Simple Coordination II with the STL reward and the shield, one remote env
    runner of 4 sub-envs, after 3 iterations of 100 env steps (updates from the second on)."""
    from callbacks.stl import stl_callbacks
    from envs.scenarios import get_scenario
    from stlmarl.rllib import register_scenario_env
    from stlmarl.rllib.algorithms import maddpg_config
    from stlmarl.rllib.settings import MADDPGSettings

    scenario = get_scenario("simple_coordination2")
    register_scenario_env("maddpg_test_sc2", scenario.make_env)
    settings = MADDPGSettings(learning_starts=150, train_batch_size=64, env_steps_per_update=50)
    algo = maddpg_config(
        env="maddpg_test_sc2",
        env_config={"run_seed": 0},
        agents=[f"agent_{i}" for i in range(3)],
        callbacks=stl_callbacks(scenario.spec_path, reward="stl"),
        shield_spec=scenario.spec_path,
        env_runners=1,
        envs_per_runner=4,
        settings=settings,
    ).build_algo()
    results = [algo.train() for _ in range(3)]
    yield algo, results
    algo.stop()


def test_training_updates_and_syncs_the_env_runners_actor(trained):
    algo, results = trained
    assert len(algo.replay) == 300
    updates = results[-1]["learners"]["shared"]["num_target_updates"]
    assert updates == 4  # 2 per 100 env steps, from the second iteration on
    learner_actor = algo.learner_group._learner.module["shared"].actor.state_dict()
    (runner_actor,) = algo.env_runner_group.foreach_env_runner(
        lambda runner: {k: v.clone() for k, v in runner.module["shared"].actor.state_dict().items()},
        local_env_runner=False,
    )
    for name, value in learner_actor.items():
        torch.testing.assert_close(runner_actor[name], value)
    (runner_module,) = algo.env_runner_group.foreach_env_runner(
        lambda runner: sorted(n for n, _ in runner.module["shared"].named_children()), local_env_runner=False
    )
    assert runner_module == ["actor"]  # inference-only: no critic, no targets on the runners


def test_replayed_actions_are_the_ones_the_shield_allowed(trained):
    algo, _ = trained
    data = algo.replay._data
    rows = data["acted"][: len(algo.replay)]
    taken = np.take_along_axis(data["mask"][: len(algo.replay)], data["action"][: len(algo.replay), :, None], -1)[
        ..., 0
    ]
    assert taken[rows].all()
    assert (~data["mask"][: len(algo.replay)][rows]).any()  # the shield did remove actions here


def test_the_targets_move_by_tau_per_update(trained):
    algo, _ = trained
    tau = algo.config.tau
    module = algo.learner_group._learner.module["shared"]
    pairs = {"actor": module.target_actor, "critic": module.target_critic}
    before = {name: {k: v.clone() for k, v in net.state_dict().items()} for name, net in pairs.items()}
    main_before = {k: v.clone() for k, v in module.critic.state_dict().items()}
    rows = algo.replay.sample(64, ["shared"] * 3)
    from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch

    algo.learner_group.update(batch=MultiAgentBatch({"shared": SampleBatch(rows["shared"])}, env_steps=64))
    for name, target in pairs.items():
        main = getattr(module, name).state_dict()
        for key, value in target.state_dict().items():
            torch.testing.assert_close(value, (1 - tau) * before[name][key] + tau * main[key])
    assert any(not torch.equal(module.critic.state_dict()[k], v) for k, v in main_before.items())  # it learned


def test_one_module_per_agent_trains_each_on_its_own_rows(ray_session):
    """``shared_policy=False``: three modules, each updated on its agent's rows with the other
    agents' target actors in its critic target (the learner's compute_losses over all modules)."""
    from callbacks.stl import stl_callbacks
    from envs.scenarios import get_scenario
    from stlmarl.rllib import register_scenario_env
    from stlmarl.rllib.algorithms import maddpg_config
    from stlmarl.rllib.settings import MADDPGSettings

    scenario = get_scenario("simple_spread2")
    register_scenario_env("maddpg_test_ss2", scenario.make_env)
    agents = [f"agent_{i}" for i in range(3)]
    algo = maddpg_config(
        env="maddpg_test_ss2",
        env_config={"run_seed": 1},
        agents=agents,
        callbacks=stl_callbacks(scenario.spec_path, reward="baseline"),
        shared_policy=False,
        env_runners=0,
        envs_per_runner=2,
        settings=MADDPGSettings(learning_starts=0, train_batch_size=32, env_steps_per_update=25),
    ).build_algo()
    try:
        learner = algo.learner_group._learner
        before = {a: {k: v.clone() for k, v in learner.module[a].actor.state_dict().items()} for a in agents}
        result = algo.train()
        assert set(result["learners"]) - {"__all_modules__"} == set(agents)
        for agent in agents:
            assert result["learners"][agent]["num_target_updates"] == 2  # 50 env steps, one update per 25
            after = learner.module[agent].actor.state_dict()
            assert any(not torch.equal(after[k], v) for k, v in before[agent].items()), agent
    finally:
        algo.stop()
