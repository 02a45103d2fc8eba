"""Env lanes: seeds, termination vs truncation, exact episode accounting, greedy assessment."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from gp_torchrl import Forest, make_policy_actor, make_pset, parse_tree
from gp_torchrl.rl.assessment import Assessment, EpisodeTracker, LaneAccounts, assess
from gp_torchrl.rl.envs import lane_seeds, make_lanes

torch.set_num_threads(1)

CARTPOLE = "CartPole-v1"


class ConstantAction(nn.Module):
    """``[K, N, n]`` observations -> ``[K, N]`` actions, all equal to ``action``."""

    def __init__(self, action: int):
        super().__init__()
        self.action = action

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return torch.full(observation.shape[:-1], self.action, dtype=torch.long)


def constant_policy(action: int) -> TensorDictModule:
    return TensorDictModule(ConstantAction(action), in_keys=["observation"], out_keys=["action"])


def gym_reference(seed: int, n_steps: int, action: int, max_episode_steps: int | None = None):
    """A plain gymnasium loop on one lane.

    Per step: (obs, reward, next_obs, terminated, truncated)."""
    env = gym.make(CARTPOLE, max_episode_steps=max_episode_steps)
    obs, _ = env.reset(seed=seed)
    rows = []
    for _ in range(n_steps):
        next_obs, reward, terminated, truncated, _ = env.step(action)
        rows.append((obs, reward, next_obs, terminated, truncated))
        obs = env.reset()[0] if terminated or truncated else next_obs
    return rows


def check_against_reference(rollout, seeds, action, max_episode_steps):
    """``rollout`` ``[K, N, T]`` (``env.rollout``): each lane equals its plain gymnasium loop."""
    k, n, t = rollout.batch_size
    flat = rollout.reshape(k * n, t)
    for i, seed in enumerate(seeds):
        ref = gym_reference(seed, t, action, max_episode_steps)
        columns = (np.array(col) for col in zip(*ref, strict=True))
        obs, reward, next_obs, terminated, truncated = columns
        np.testing.assert_array_equal(flat["observation"][i].numpy(), obs.astype(np.float32))
        np.testing.assert_array_equal(
            flat["next", "observation"][i].numpy(), next_obs.astype(np.float32)
        )
        np.testing.assert_array_equal(flat["next", "reward"][i, :, 0].numpy(), reward)
        np.testing.assert_array_equal(flat["next", "terminated"][i, :, 0].numpy(), terminated)
        np.testing.assert_array_equal(flat["next", "truncated"][i, :, 0].numpy(), truncated)
        np.testing.assert_array_equal(flat["next", "done"][i, :, 0].numpy(), terminated | truncated)


# --- building the lanes ---------------------------------------------------------------------------
def test_lanes_shape_and_keys():
    env = make_lanes(CARTPOLE, 3, 2, seed=0)
    assert env.batch_size == torch.Size([3, 2])
    td = env.reset()
    assert td["observation"].shape == (3, 2, 4)
    td = env.rand_step(td)
    assert td["action"].shape == (3, 2) and td["action"].dtype == torch.long
    assert td["next", "reward"].shape == (3, 2, 1)
    for key in ("done", "terminated", "truncated"):
        assert td["next", key].shape == (3, 2, 1) and td["next", key].dtype == torch.bool


def test_lane_seeds_distinct_and_reproducible():
    assert len(set(lane_seeds(0, 50) + lane_seeds(1, 50))) == 100
    policy = constant_policy(1)
    runs = [
        make_lanes(CARTPOLE, 2, 3, seed=s).rollout(12, policy, break_when_any_done=False)
        for s in (5, 5, 6)
    ]
    same, other = runs[0]["observation"], runs[2]["observation"]
    torch.testing.assert_close(same, runs[1]["observation"], rtol=0, atol=0)
    assert not torch.equal(same, other)
    first = same[..., 0, :].reshape(6, 4)  # first observation of each lane: all distinct
    assert len({tuple(row.tolist()) for row in first}) == 6
    expected = [gym.make(CARTPOLE).reset(seed=s)[0] for s in lane_seeds(5, 6)]
    np.testing.assert_array_equal(first.numpy(), np.stack(expected))


def test_truncation_flags_and_no_bogus_reset_transition():
    """max_episode_steps=5: truncated (not terminated) exactly at steps 5, 10, ... of each lane;
    the step after carries the new episode's reset observation, the action's real reward, and
    ("next", "observation") at the truncation is the true last observation."""
    env = make_lanes(CARTPOLE, 2, 2, seed=1, max_episode_steps=5)
    rollout = env.rollout(12, constant_policy(0), break_when_any_done=False)
    truncated = rollout["next", "truncated"][..., 0]
    expected = torch.zeros(12, dtype=torch.bool)
    expected[[4, 9]] = True
    assert (truncated == expected).all()
    assert not rollout["next", "terminated"].any()
    assert (rollout["next", "reward"] == 1).all()  # gymnasium's NEXT_STEP would give a 0 here
    check_against_reference(rollout, lane_seeds(1, 4), action=0, max_episode_steps=5)


def test_termination_flags():
    """Always pushing left makes the pole fall: terminated, not truncated, at the same step as a
    plain gymnasium loop, lane by lane (episodes of different lengths)."""
    env = make_lanes(CARTPOLE, 2, 2, seed=2)
    rollout = env.rollout(25, constant_policy(0), break_when_any_done=False)
    terminated = rollout["next", "terminated"][..., 0]
    assert terminated.any(-1).all()  # every lane has ended at least one episode
    assert not rollout["next", "truncated"].any()
    check_against_reference(rollout, lane_seeds(2, 4), action=0, max_episode_steps=None)


def test_step_mask_pauses_lanes():
    """torchrl's partial-step key ``"_step"``: paused lanes are not simulated (same observation,
    reward 0, not done); the others step as usual."""
    env = make_lanes(CARTPOLE, 1, 3, seed=0)
    td = env.reset()
    td["action"] = torch.zeros(1, 3, dtype=torch.long)
    _, td = env.step_and_maybe_reset(td)
    before = td["observation"].clone()
    td["action"] = torch.zeros(1, 3, dtype=torch.long)
    td["_step"] = torch.tensor([[True, False, True]])
    td = env.step(td)
    after = td["next", "observation"]
    assert not torch.equal(after[0, 0], before[0, 0])
    assert torch.equal(after[0, 1], before[0, 1])
    assert td["next", "reward"][0, :, 0].tolist() == [1.0, 0.0, 1.0]
    assert not td["next", "done"][0, 1, 0]


@pytest.mark.parametrize(
    ("env_id", "match"),
    [
        ("Blackjack-v1", r"Blackjack-v1 has the observation space Tuple.*flat"),
        ("NoSuchEnv-v0", r"unknown Gymnasium environment 'NoSuchEnv-v0'"),
    ],
)
def test_bad_env_rejected(env_id, match):
    with pytest.raises(ValueError, match=match):
        make_lanes(env_id, 2, 2, seed=0)


@pytest.mark.parametrize(("k", "n", "seed"), [(0, 2, 0), (2, 0, 0), (2, 2, -1)])
def test_bad_sizes_rejected(k, n, seed):
    with pytest.raises(ValueError):
        make_lanes(CARTPOLE, k, n, seed=seed)


# --- episode accounting ---------------------------------------------------------------------------
def reference_accounting(rewards, dones, quota):
    """Pure-Python reference of the quota rule for one individual: ``rewards``, ``dones``
    ``[T, N]``. Returns per-slot (return, length) in start order, and counted frames."""
    n = len(dones[0])
    slot = [j if j < quota else None for j in range(n)]
    started, ret, length, frames, out = min(n, quota), [0.0] * n, [0] * n, 0, {}
    for reward_t, done_t in zip(rewards, dones, strict=True):
        ended = []
        for j in range(n):
            if slot[j] is None:
                continue
            ret[j] += reward_t[j]
            length[j] += 1
            frames += 1
            if done_t[j]:
                out[slot[j]] = (ret[j], length[j])
                ret[j], length[j] = 0.0, 0
                ended.append(j)
        for j in ended:  # lowest lane first
            slot[j] = started if started < quota else None
            started += started < quota
        if all(s is None for s in slot):
            break
    assert len(out) == quota, "reference ran out of steps"
    return [out[s] for s in range(quota)], frames


@pytest.mark.parametrize("n_lanes", [1, 3, 4, 9])
def test_tracker_exact_quota(n_lanes):
    """Each individual completes exactly its quota (N < E, N == E, N > E, a zero quota), in start
    order, frames = sum of lengths; synthetic rewards and dones, checked against a reference."""
    k, quota = 3, torch.tensor([4, 0, 2])
    g = torch.Generator().manual_seed(n_lanes)
    rewards = torch.randint(-3, 4, (200, k, n_lanes), generator=g).double()
    dones = torch.rand(200, k, n_lanes, generator=g) < 0.3
    tracker = EpisodeTracker(k, n_lanes, quota)
    steps = 0
    while not tracker.finished:
        counted = tracker.update(rewards[steps], dones[steps])
        assert counted.shape == (k, n_lanes)
        steps += 1
    assert tracker.completed.tolist() == quota.tolist()
    assert int(tracker.frames) == int(tracker.lengths.sum())
    frames = 0
    for i in range(k):
        ref, ref_frames = reference_accounting(
            rewards[:steps, i].tolist(), dones[:steps, i].tolist(), int(quota[i])
        )
        frames += ref_frames
        e = int(quota[i])
        assert tracker.returns[i, :e].tolist() == [r for r, _ in ref]
        assert tracker.lengths[i, :e].tolist() == [length for _, length in ref]
        assert tracker.returns[i, e:].isnan().all()
    assert int(tracker.frames) == frames
    batched = EpisodeTracker(k, n_lanes, quota)  # the same, fed as one [K, N, T] rollout
    counted = batched.update_rollout(rewards.permute(1, 2, 0), dones.permute(1, 2, 0))
    assert counted.shape == (k, n_lanes, 200) and int(counted.sum()) == frames
    assert torch.equal(batched.returns.nan_to_num(-99), tracker.returns.nan_to_num(-99))
    accounts = LaneAccounts(k, n_lanes, quota.numpy())  # the direct loop's numpy twin
    for t in range(steps):
        restart = accounts.update(rewards[t].numpy(), dones[t].numpy())
        if restart is not None:  # the lanes that start another episode: ended and under quota
            assert not (restart & ~dones[t].numpy()).any()
    assert accounts.n_active == 0 and accounts.frames == frames
    assert accounts.completed.tolist() == quota.tolist()
    assert np.array_equal(np.nan_to_num(accounts.returns, nan=-99),
                          tracker.returns.nan_to_num(-99).numpy())
    assert np.array_equal(accounts.lengths, tracker.lengths.numpy())


def test_tracker_ignores_frozen_lanes():
    tracker = EpisodeTracker(1, 2, 1)  # lane 1 frozen from the start
    tracker.update(torch.tensor([[1.0, 5.0]]), torch.tensor([[False, True]]))
    tracker.update(torch.tensor([[1.0, 5.0]]), torch.tensor([[True, True]]))
    assert tracker.finished and tracker.returns.tolist() == [[2.0]]
    assert int(tracker.frames) == 2 and tracker.episodes == 1


# --- assessment -----------------------------------------------------------------------------------
def gym_assess_reference(seeds, quota, action, n_steps=150):
    """Plain gymnasium lanes of one individual, stepped in lockstep, under the quota rule."""
    envs = [gym.make(CARTPOLE) for _ in seeds]
    for env, seed in zip(envs, seeds, strict=True):
        env.reset(seed=seed)
    rewards, dones = [], []
    for _ in range(n_steps):
        steps = [env.step(action) for env in envs]
        for env, (_, _, term, trunc, _) in zip(envs, steps, strict=True):
            if term or trunc:
                env.reset()
        rewards.append([r for _, r, _, _, _ in steps])
        dones.append([term or trunc for _, _, term, trunc, _ in steps])
    return reference_accounting(rewards, dones, quota)


@pytest.mark.parametrize("n_lanes", [1, 3, 5])
def test_assess_matches_plain_gymnasium(n_lanes):
    k, episodes, seed = 2, 3, 4
    env = make_lanes(CARTPOLE, k, n_lanes, seed=seed)
    result = assess(env, constant_policy(1), episodes)
    assert isinstance(result, Assessment)
    assert result.returns.shape == (k, episodes) and result.lengths.shape == (k, episodes)
    seeds = lane_seeds(seed, k * n_lanes)
    frames = 0
    for i in range(k):
        ref, ref_frames = gym_assess_reference(seeds[i * n_lanes : (i + 1) * n_lanes], episodes, 1)
        assert result.returns[i].tolist() == [r for r, _ in ref]
        assert result.lengths[i].tolist() == [length for _, length in ref]
        frames += ref_frames
    assert result.frames == frames == int(result.lengths.sum())
    assert result.episodes == k * episodes
    torch.testing.assert_close(result.mean, result.returns.mean(1))
    torch.testing.assert_close(result.std, result.returns.std(1, unbiased=False))
    if n_lanes > episodes:  # frozen lanes were never simulated
        vec = env.base_env._env
        idle = [vec.envs[i * n_lanes + j] for i in range(k) for j in range(episodes, n_lanes)]
        assert all(e.get_wrapper_attr("_elapsed_steps") == 0 for e in idle)


def test_assess_forest_policy():
    """A Forest direct policy: ``3 x2 + x3 > 0`` (as argmax of [0, 3 x2 + x3]) balances the pole
    for the whole (short) episode; always-left does not."""
    pset = make_pset(4)
    good = [parse_tree("0.0", pset), parse_tree("add(mul(x2, 3.0), x3)", pset)]
    left = [parse_tree("1.0", pset), parse_tree("0.0", pset)]
    policy = make_policy_actor(Forest([good, left], pset))
    env = make_lanes(CARTPOLE, 2, 2, seed=0, max_episode_steps=60)
    result = assess(env, policy, 3)
    assert result.returns[0].tolist() == [60.0, 60.0, 60.0]
    assert (result.returns[1] < 20).all()


def test_assess_per_individual_quota_and_guard():
    env = make_lanes(CARTPOLE, 3, 2, seed=0, max_episode_steps=5)
    result = assess(env, constant_policy(0), torch.tensor([3, 0, 1]))
    assert result.returns.shape == (3, 3)
    assert (~result.returns.isnan()).sum(1).tolist() == [3, 0, 1]
    assert result.frames == 20 and result.episodes == 4
    with pytest.raises(RuntimeError, match="quotas not met"):
        assess(env, constant_policy(0), 2, max_steps=3)


@pytest.mark.parametrize(
    ("env_id", "steps"), [(CARTPOLE, 200), ("MountainCar-v0", 120), ("LunarLander-v3", 150)]
)
def test_direct_assessment_equals_the_torchrl_loop(env_id, steps):
    """assess's direct loop on the vector env gives the very episodes of torchrl's loop: same
    returns (float32 rewards), lengths and frames, with per-individual quotas and paused lanes."""
    import random

    from gp_torchrl.rl.envs import reseed
    from gp_torchrl.trees.evolution import init_population

    probe = gym.make(env_id)
    n_inputs, n_actions = probe.observation_space.shape[0], int(probe.action_space.n)
    probe.close()
    pset = make_pset(n_inputs, "small", constant_range=(-2.0, 2.0))
    random.seed(1)
    population = init_population(pset, 4, n_actions, min_depth=1, max_depth=4)
    policy = make_policy_actor(Forest(population, pset))
    env = make_lanes(env_id, 4, 3, seed=0, max_episode_steps=steps)
    quota = torch.tensor([2, 5, 0, 3])
    results = []
    for direct in (True, False, True):
        reseed(env, 11)
        results.append(assess(env, policy, quota, direct=direct))
    env.close()
    for other in results[1:]:
        assert torch.equal(results[0].returns.nan_to_num(-1e9), other.returns.nan_to_num(-1e9))
        assert torch.equal(results[0].lengths, other.lengths)
        assert results[0].frames == other.frames
    assert results[0].episodes == 10


def test_direct_loop_calls_a_plain_policy_chain_on_tensors_and_anything_else_by_tensordict():
    """The direct loop's fast path: make_policy_actor's chain of plain modules becomes bare
    tensor calls giving the actor's own actions; a Q-actor (QValueModule) is left to tensordict."""
    import random

    from tensordict import TensorDict

    from gp_torchrl import make_q_actor
    from gp_torchrl.rl.assessment import _tensor_chain
    from gp_torchrl.trees.evolution import init_population

    pset = make_pset(4, "small", constant_range=(-2.0, 2.0))
    random.seed(3)
    forest = Forest(init_population(pset, 5, 2, min_depth=1, max_depth=4), pset)
    actor = make_policy_actor(forest)
    chain = _tensor_chain(actor)
    observation = torch.randn(5, 3, 4)
    with torch.no_grad():
        expected = actor(TensorDict({"observation": observation}, [5, 3]))["action"]
        assert torch.equal(chain(observation), expected)
    assert _tensor_chain(make_q_actor(forest, action_space="categorical")) is None
    assert _tensor_chain(actor.module[0]) is None  # not a sequence


def test_direct_loop_runs_forest_and_program_policies_on_numpy_arrays(monkeypatch):
    """make_policy_actor(Forest) in the direct loop: the compiled evaluator bound once
    (Forest.numpy_forward) and ArgmaxAction.numpy on the vector env's ``[K*N, n]`` arrays give
    the actor's own actions, for argmax over several trees and for one bool tree, and so does a
    Linear GP ProgramBatch of the ops its compiled interpreter takes; anything else (a Q-actor,
    a Forest without the compiled evaluator, Linear GP programs with sin) gets None and takes
    the tensor paths."""
    import random

    from tensordict import TensorDict

    from gp_torchrl import make_q_actor
    from gp_torchrl.linear import LinearGPSpec, ProgramBatch, random_program
    from gp_torchrl.rl.assessment import _array_chain
    from gp_torchrl.trees.evolution import init_population

    k, n = 5, 3
    observation = torch.randn(k, n, 4)
    random.seed(4)
    for pset, n_trees in ((make_pset(4, "small", constant_range=(-2.0, 2.0)), 2),
                          (make_pset(4, "small", output_type=bool), 1)):
        forest = Forest(init_population(pset, k, n_trees, min_depth=1, max_depth=4), pset)
        actor = make_policy_actor(forest)
        chain = _array_chain(actor, n)
        with torch.no_grad():
            expected = actor(TensorDict({"observation": observation}, [k, n]))["action"]
        actions = chain(observation.reshape(k * n, 4).numpy())
        assert actions.shape == (k * n,)
        assert actions.tolist() == expected.reshape(-1).tolist()
    assert _array_chain(make_q_actor(forest, action_space="categorical"), n) is None
    monkeypatch.setattr(Forest, "native", False)
    assert _array_chain(actor, n) is None
    monkeypatch.undo()
    spec = LinearGPSpec(n_inputs=4, n_outputs=2, n_calc=3, constants=(1.0,), ops=("add", "mul"))
    programs = [random_program(spec, 1, 4) for _ in range(k)]
    actor = make_policy_actor(ProgramBatch(programs))  # ProgramBatch.numpy_forward: its ops
    with torch.no_grad():
        expected = actor(TensorDict({"observation": observation}, [k, n]))["action"]
    chain = _array_chain(actor, n)
    assert chain(observation.reshape(k * n, 4).numpy()).tolist() == expected.reshape(-1).tolist()
    spec = LinearGPSpec(n_inputs=4, n_outputs=2, n_calc=3, constants=(1.0,), ops=("sin",))
    programs = [random_program(spec, 1, 4) for _ in range(k)]  # sin: left to torch
    assert _array_chain(make_policy_actor(ProgramBatch(programs)), n) is None
