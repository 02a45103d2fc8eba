"""Bounded flat Box action spaces (continuous control, GPRL): spaces, lanes, clipping actors,
assessment, Linear GP continuous specs, and Box entries (``action_bounds``) saved and loaded."""

from __future__ import annotations

import json
import random

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from gp_torchrl import (
    ClipAction,
    EnvSpaces,
    Forest,
    SpaceError,
    make_deterministic_actor,
    make_policy_actor,
    make_pset,
    parse_tree,
    policy_from_entry,
    probe_spaces,
    random_forest,
)
from gp_torchrl.linear import (
    LinearGPSpec,
    Program,
    ProgramBatch,
    make_spec,
    program_body,
    program_from_dict,
    program_to_dict,
    random_program,
    reference_outputs,
)
from gp_torchrl.rl.assessment import _array_chain, assess
from gp_torchrl.rl.envs import lane_seeds, lane_vector_env, make_lanes, reseed
from gp_torchrl.rl.spaces import action_bounds
from gp_torchrl.trees.export import individual_to_dict

torch.set_num_threads(1)

PENDULUM = "Pendulum-v1"
HUGE = 1e30


# --- tiny envs with spaces gp_torchrl refuses -----------------------------------------------------
class _SpacesEnv(gym.Env):
    """An env with given spaces (only probed, never stepped)."""

    def __init__(self, observation_space, action_space):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, True, False, {}


FLAT = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
REFUSED = {
    "GpTest/UnboundedBox-v0": (FLAT, gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
                               "must be bounded"),
    "GpTest/HalfBoundedBox-v0": (FLAT, gym.spaces.Box(np.array([-1.0, 0.0], np.float32),
                                                      np.array([1.0, np.inf], np.float32)),
                                 "must be bounded"),
    "GpTest/MatrixBox-v0": (FLAT, gym.spaces.Box(-1.0, 1.0, (2, 2), np.float32), "flat"),
    "GpTest/MultiDiscrete-v0": (FLAT, gym.spaces.MultiDiscrete([2, 3]),
                                "only Discrete and bounded flat Box"),
    "GpTest/DictObservation-v0": (gym.spaces.Dict({"a": FLAT, "b": FLAT}),
                                  gym.spaces.Discrete(2), "observation space Dict.*flat"),
    "GpTest/ImageObservation-v0": (gym.spaces.Box(0, 255, (8, 8, 3), np.uint8),
                                   gym.spaces.Box(-1.0, 1.0, (1,), np.float32), "flat"),
}
for _id, (_obs, _act, _) in REFUSED.items():
    if _id not in gym.registry:
        gym.register(_id, entry_point=_SpacesEnv,
                     kwargs={"observation_space": _obs, "action_space": _act})


def test_probe_spaces_describes_discrete_and_box_envs():
    assert probe_spaces("CartPole-v1") == EnvSpaces(4, "discrete", 2)
    pendulum = probe_spaces(PENDULUM)
    assert pendulum == EnvSpaces(3, "box", 1, (-2.0,), (2.0,))
    assert pendulum.continuous and pendulum.bounds == ((-2.0,), (2.0,))
    car = probe_spaces("MountainCarContinuous-v0")
    assert (car.kind, car.n_inputs, car.n_actions, car.low, car.high) == (
        "box", 2, 1, (-1.0,), (1.0,))


@pytest.mark.parametrize("env_id", [*sorted(REFUSED), "NoSuchEnv-v0", "Blackjack-v1"])
def test_probe_spaces_refuses_in_one_line_naming_the_id(env_id):
    match = REFUSED[env_id][2] if env_id in REFUSED else (
        "unknown Gymnasium environment" if env_id == "NoSuchEnv-v0" else "observation space")
    with pytest.raises(SpaceError, match=match) as info:
        probe_spaces(env_id)
    message = str(info.value)
    assert "\n" not in message and env_id in message
    assert isinstance(info.value, ValueError)
    with pytest.raises(ValueError, match=match):  # make_lanes decides in the same place
        make_lanes(env_id, 1, 1, seed=0)


# --- lanes ----------------------------------------------------------------------------------------
def _lane_run(env_id, workers, steps=12):
    """Observations and rewards of ``[2, 3]`` lanes under fixed random actions (beyond the
    bounds too) and a pause mask on some steps."""
    env = make_lanes(env_id, 2, 3, seed=5, max_episode_steps=8, workers=workers)
    generator = torch.Generator().manual_seed(0)
    try:
        assert env.full_action_spec["action"].shape == (2, 3, 1)
        assert env.full_action_spec["action"].dtype == torch.float32
        td = env.reset()
        observations, rewards = [td["observation"].clone()], []
        for t in range(steps):
            td["action"] = torch.rand(2, 3, 1, generator=generator) * 6 - 3
            if t % 3 == 1:
                td["_step"] = torch.tensor([[True, False, True], [False, False, True]])
            td, td_next = env.step_and_maybe_reset(td)
            observations.append(td["next", "observation"].clone())
            rewards.append(td["next", "reward"].clone())
            td = td_next.exclude("_step")
        return torch.stack(observations), torch.stack(rewards)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", [PENDULUM, "MountainCarContinuous-v0"])
def test_box_lanes_step_alike_in_process_and_in_workers(env_id):
    one, two = _lane_run(env_id, 1), _lane_run(env_id, 2)
    assert torch.equal(one[0], two[0]) and torch.equal(one[1], two[1])
    assert one[0].shape == (13, 2, 3, probe_spaces(env_id).n_inputs)


def test_box_lanes_equal_plain_gymnasium():
    env = make_lanes(PENDULUM, 1, 2, seed=3)
    td = env.reset()
    actions = [np.array([a], np.float32) for a in (0.5, -1.25, 2.0, -2.0)]
    seen = []
    for action in actions:
        td["action"] = torch.as_tensor(action).expand(1, 2, 1).clone()
        td, td_next = env.step_and_maybe_reset(td)
        seen.append(td["next", "observation"][0].numpy().copy())
        td = td_next
    env.close()
    for lane, seed in enumerate(lane_seeds(3, 2)):
        plain = gym.make(PENDULUM)
        plain.reset(seed=seed)
        for t, action in enumerate(actions):
            obs = plain.step(action)[0]
            np.testing.assert_array_equal(seen[t][lane], obs.astype(np.float32))


# --- clipping actors ------------------------------------------------------------------------------
def test_clip_action_keeps_every_action_within_the_bounds():
    clip = ClipAction([-2.0, 0.0], [2.0, 0.5])
    outputs = torch.tensor([[HUGE, -HUGE], [float("inf"), float("-inf")], [float("nan"), 0.25],
                            [-1.0, float("nan")], [1.5, 3.0]])
    actions = clip(outputs)
    assert actions.dtype == torch.float32
    assert actions.tolist() == [[2.0, 0.0], [2.0, 0.0], [2.0, 0.25], [-1.0, 0.5], [1.5, 0.5]]
    np.testing.assert_array_equal(clip.numpy(outputs.numpy()), actions.numpy())
    wide = torch.randn(50, 2, dtype=torch.float64) * 10
    assert torch.equal(clip(wide), torch.from_numpy(clip.numpy(wide.numpy())))
    with pytest.raises(ValueError, match="below"):
        ClipAction([1.0], [1.0])
    with pytest.raises(ValueError, match="finite"):
        ClipAction([-float("inf")], [1.0])
    with pytest.raises(ValueError, match="float32"):
        ClipAction([-1e300], [1.0])


def _huge_forest(k=3):
    """K Pendulum policies (3 inputs, 1 output), outputs up to ~1e30 and down to -1e30."""
    pset = make_pset(3, "small", constant_range=(-2.0, 2.0))
    texts = ["mul(x2, 1e+30)", "sub(x0, 1e+30)", "mul(add(x2, x1), -0.75)"]
    return Forest([[parse_tree(t, pset)] for t in texts[:k]], pset), pset


def test_forest_policy_actor_clips_its_outputs():
    forest, _ = _huge_forest()
    env = make_lanes(PENDULUM, 3, 2, seed=0)
    actor = make_policy_actor(forest, env=env)
    observation = torch.randn(3, 2, 3) * 5
    with torch.no_grad():
        td = actor(TensorDict({"observation": observation}, [3, 2]))
    action = td["action"]
    assert action.shape == (3, 2, 1) and action.dtype == torch.float32
    assert ((action >= -2) & (action <= 2)).all()
    assert (action[1] == -2).all() and action[0].abs().eq(2).all()
    assert torch.equal(action, td["policy_output"].clamp(-2, 2))
    # the same from explicit bounds; a clash with the spec, or a wrong count, is refused
    explicit = make_policy_actor(forest, action_low=[-2.0], action_high=[2.0])
    with torch.no_grad():
        assert torch.equal(explicit(TensorDict({"observation": observation}, [3, 2]))["action"],
                           action)
    with pytest.raises(ValueError, match="action bounds"):
        make_policy_actor(forest, env=env, action_low=[-1.0], action_high=[1.0])
    with pytest.raises(ValueError, match="2 dimensions"):
        make_policy_actor(forest, action_low=[-1.0, -1.0], action_high=[1.0, 1.0])
    env.close()


def test_array_chain_clips_as_the_actor():
    forest, _ = _huge_forest()
    actor = make_policy_actor(forest, action_low=[-2.0], action_high=[2.0])
    chain = _array_chain(actor, 4)
    assert chain is not None
    observation = torch.randn(3, 4, 3) * 3
    with torch.no_grad():
        expected = actor(TensorDict({"observation": observation}, [3, 4]))["action"]
    actions = chain(observation.reshape(12, 3).numpy())
    assert actions.shape == (12, 1) and actions.dtype == np.float32
    np.testing.assert_array_equal(actions, expected.reshape(12, 1).numpy())


class _RecordActions:
    """Wraps a vector env's ``step`` (an instance attribute) to keep every action it gets."""

    def __init__(self, vec):
        self.step, self.actions = vec.step, []
        vec.step = self

    def __call__(self, actions):
        self.actions.append(np.array(actions, copy=True))
        return self.step(actions)


def test_direct_assessment_equals_the_torchrl_loop_on_box_actions():
    """The Box version of test_envs.py::test_direct_assessment_equals_the_torchrl_loop: the
    direct (numpy clip) loop and torchrl's give the same episodes, every action in bounds."""
    from gp_torchrl.trees.evolution import init_population

    _, pset = _huge_forest()
    random.seed(7)
    huge = [[parse_tree(t, pset)] for t in ("mul(x2, 1e+30)", "sub(x0, 1e+30)")]
    population = Forest([*init_population(pset, 2, 1, min_depth=1, max_depth=4), *huge], pset)
    env = make_lanes(PENDULUM, 4, 3, seed=0, max_episode_steps=40)
    policy = make_policy_actor(population, env=env)
    recorder = _RecordActions(lane_vector_env(env))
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
    assert results[0].episodes == 10 and results[0].frames == 400
    actions = np.concatenate(recorder.actions)
    assert actions.shape[1:] == (1,) and actions.dtype == np.float32
    assert (np.abs(actions) <= 2).all() and (np.abs(actions) == 2).any()


def test_box_assess_matches_plain_gymnasium():
    """The Box version of test_envs.py::test_assess_matches_plain_gymnasium: a clipped tree
    policy on lanes gives the returns of a plain gymnasium loop of each lane."""
    pset = make_pset(3)
    individuals = [[parse_tree("mul(x2, -3.0)", pset)], [parse_tree("add(x0, 5.0)", pset)]]
    policy = make_policy_actor(Forest(individuals, pset), action_low=[-2.0],
                               action_high=[2.0])
    k, n, episodes, seed, steps = 2, 2, 3, 4, 25
    env = make_lanes(PENDULUM, k, n, seed=seed, max_episode_steps=steps)
    for direct in (True, False):
        reseed(env, seed)
        result = assess(env, policy, episodes, direct=direct)
        seeds = lane_seeds(seed, k * n)
        for i, rule in enumerate((lambda o: o[2] * np.float32(-3.0),
                                  lambda o: o[0] + np.float32(5.0))):
            lanes = [gym.make(PENDULUM, max_episode_steps=steps) for _ in range(n)]
            obs = [lane.reset(seed=s)[0] for lane, s in zip(lanes, seeds[i * n:(i + 1) * n],
                                                             strict=True)]
            expected = []
            for e in range(episodes):  # lane e % n runs episode e (one at a time: equal lengths)
                j, total, done = e % n, np.float32(0.0), False
                while not done:
                    action = np.clip(rule(obs[j].astype(np.float32)), -2.0, 2.0)
                    obs[j], reward, terminated, truncated, _ = lanes[j].step(
                        np.array([action], np.float32))
                    total = float(total) + float(np.float32(reward))
                    done = terminated or truncated
                obs[j] = lanes[j].reset()[0]
                expected.append(total)
            assert result.returns[i].tolist() == pytest.approx(expected, abs=1e-9, rel=0)
        assert result.lengths.eq(steps).all()
    env.close()


def test_deterministic_actor_for_torchrl_scripts():
    """make_deterministic_actor: a TensorDictModule for a Bounded spec (TD3/DDPG's actor line),
    single=True Forest [*batch, n] -> [*batch, A], actions clipped, gradients to constants."""
    from torchrl.envs import GymEnv

    env = GymEnv(PENDULUM)
    forest = random_forest(env, seed=1)
    assert forest.single and forest.n_outputs == 1
    actor = make_deterministic_actor(forest, env=env)
    rollout = env.rollout(10, actor)
    assert rollout["action"].shape == (10, 1)
    assert (rollout["action"].abs() <= 2).all()
    pset = make_pset(3)
    steep = Forest([[parse_tree("mul(x0, 1e+30)", pset)]], pset, single=True)
    actor = make_deterministic_actor(steep, spec=env.full_action_spec)
    out = actor(TensorDict({"observation": torch.tensor([[1.0, 0, 0], [-1.0, 0, 0]])}, [2]))
    assert out["action"].tolist() == [[2.0], [-2.0]]
    gentle = Forest([[parse_tree("mul(x0, 0.5)", pset)]], pset, single=True)
    actor = make_deterministic_actor(gentle, env=env)
    actor(TensorDict({"observation": torch.ones(4, 3)}, [4]))["action"].sum().backward()
    assert gentle.constants.grad is not None and gentle.constants.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="Bounded"):
        make_deterministic_actor(forest, env=GymEnv("CartPole-v1"))
    from gp_torchrl import make_q_actor

    with pytest.raises(ValueError, match="make_policy_actor or make_deterministic_actor"):
        make_q_actor(forest, env=env)
    env.close()


# --- Linear GP ------------------------------------------------------------------------------------
def test_continuous_spec_and_program_batch_clipped():
    spec = make_spec(3, 2, continuous=True, ops=("add", "mul", "sub"))
    assert spec.n_outputs == 2 and spec.continuous and not spec.threshold
    assert make_spec(3, 1, continuous=True).n_outputs == 1
    with pytest.raises(ValueError, match="single_output"):
        make_spec(3, 2, continuous=True, single_output=True)
    with pytest.raises(ValueError, match="threshold"):
        LinearGPSpec(n_inputs=3, n_outputs=1, n_calc=4, threshold=True, continuous=True)
    random.seed(2)
    programs = [random_program(spec, 2, 8) for _ in range(3)]
    # r[0] = x0 * c, r[1] = ...: multiply by 10 five times (outputs far beyond the bounds)
    blowup = [("mul", 0, spec.input_offset, spec.constant_offset + 9)] + [
        ("mul", 0, 0, spec.constant_offset + 9)] * 5 + [("sub", 1, 3, 0)]
    programs.append(Program(blowup, spec))
    batch = ProgramBatch(programs)
    assert batch.continuous
    observation = torch.randn(4, 5, 3) * 4
    raw = batch(observation)
    for k, program in enumerate(programs):
        np.testing.assert_allclose(raw[k].numpy(), reference_outputs(program, observation[k]
                                                                     .numpy()), rtol=1e-5)
    assert raw.abs().max() > 1e5
    low, high = [-1.0, -0.5], [1.0, 2.0]
    actor = make_policy_actor(batch, action_low=low, action_high=high)
    with torch.no_grad():
        action = actor(TensorDict({"observation": observation}, [4, 5]))["action"]
    assert torch.equal(action, torch.max(torch.min(raw, torch.tensor(high)), torch.tensor(low)))
    assert (action[..., 0].abs() <= 1).all() and ((action[..., 1] >= -0.5) &
                                                   (action[..., 1] <= 2)).all()
    chain = _array_chain(actor, 5)  # the compiled interpreter and the numpy clip
    assert chain is not None
    np.testing.assert_array_equal(chain(observation.reshape(20, 3).numpy()),
                                  action.reshape(20, 2).numpy())
    discrete = Program(programs[0], make_spec(3, 2, ops=("add", "mul", "sub")))
    with pytest.raises(ValueError, match="continuous"):
        ProgramBatch([programs[0], discrete])


def test_program_json_records_continuous_only_when_set():
    discrete = make_spec(3, 2)
    random.seed(0)
    program = random_program(discrete, 2, 5)
    body = program_body(program)
    assert "continuous" not in body  # a discrete program's JSON is as it was
    assert "action_bounds" not in program_to_dict(program, env="CartPole-v1")
    continuous = Program(program, make_spec(3, 2, continuous=True))
    entry = program_to_dict(continuous, env="X", action_bounds=([-1.0, -2.0], [1.0, 2.0]))
    assert entry["program"]["continuous"] is True
    assert entry["action_bounds"] == [[-1.0, -2.0], [1.0, 2.0]]
    assert all(f.startswith("clip(") and f.endswith(", -2.0, 2.0)") is (i == 1)
               for i, f in enumerate(entry["formula"]))
    assert "clipped to the bounds" in entry["listing"]
    back = program_from_dict(json.loads(json.dumps(entry)))
    assert back.spec == continuous.spec and list(back) == list(continuous)
    with pytest.raises(ValueError, match="needs action_bounds"):
        program_to_dict(continuous, env="X")
    with pytest.raises(ValueError, match="takes none"):
        program_to_dict(program, env="X", action_bounds=([-1.0, -1.0], [1.0, 1.0]))
    bad = json.loads(json.dumps(entry))
    bad["program"]["continuous"] = "yes"
    with pytest.raises(ValueError, match="continuous must be a bool"):
        program_from_dict(bad)


# --- Box entries ----------------------------------------------------------------------------------
def _actions(actor, observation):
    with torch.no_grad():
        return actor(TensorDict({"observation": observation}, list(observation.shape[:-1])))[
            "action"]


def test_tree_box_entry_round_trip():
    pset = make_pset(3, "small")
    individual = [parse_tree("sub(mul(x2, -3.0), mul(x1, 1e+30))", pset)]
    entry = individual_to_dict(individual, env=PENDULUM, algo="treegp", primitives="small",
                               action_bounds=((-2.0,), (2.0,)))
    assert entry["action_bounds"] == [[-2.0], [2.0]]
    assert entry["formula"][0].startswith("clip(") and entry["formula"][0].endswith(
        ", -2.0, 2.0)")
    loaded = policy_from_entry(json.loads(json.dumps(entry)), PENDULUM)
    original = make_policy_actor(Forest([individual], pset), action_low=[-2.0],
                                 action_high=[2.0])
    observation = torch.randn(1, 16, 3) * 3
    actions = _actions(loaded, observation)
    assert actions.shape == (1, 16, 1) and (actions.abs() <= 2).all()
    assert torch.equal(actions, _actions(original, observation))
    # the loaded policy runs on Box lanes
    env = make_lanes(PENDULUM, 1, 2, seed=0, max_episode_steps=10)
    assert assess(env, loaded, 2).lengths.tolist() == [[10, 10]]
    env.close()
    plain = individual_to_dict(individual, env=PENDULUM)
    assert "action_bounds" not in plain and not plain["formula"][0].startswith("clip(")


def test_program_box_entry_round_trip():
    spec = make_spec(3, 1, continuous=True, ops=("add", "mul"))
    random.seed(5)
    program = random_program(spec, 3, 8)
    entry = program_to_dict(program, env=PENDULUM, algo="lineargp",
                            action_bounds=([-2.0], [2.0]))
    loaded = policy_from_entry(json.loads(json.dumps(entry)), PENDULUM)
    original = make_policy_actor(ProgramBatch([program]), action_low=[-2.0], action_high=[2.0])
    observation = torch.randn(1, 16, 3) * 10
    assert torch.equal(_actions(loaded, observation), _actions(original, observation))


BOX_ENTRY = {"env": PENDULUM, "algo": "treegp", "primitives": "small", "trees": ["x2"],
             "action_bounds": [[-2.0], [2.0]]}


@pytest.mark.parametrize(("bounds", "match"), [
    ([[-2.0], [float("inf")]], "finite"),
    ([[2.0], [-2.0]], "low must be below high"),
    ([[1.0], [1.0]], "low must be below high"),
    ([[-2.0, -2.0], [2.0, 2.0]], "2 values, 1 expected"),
    ([[-2.0], [2.0, 3.0]], "2 values, 1 expected"),
    ([[True], [2.0]], "numbers"),
    ([["-2"], [2.0]], "numbers"),
    ([-2.0, 2.0], "list of numbers"),
    ([[-2.0], [2.0], [0.0]], r"\[\[low"),
    (None, r"\[\[low"),
    ("[-2, 2]", r"\[\[low"),
])
def test_bad_action_bounds_are_one_line_errors(bounds, match):
    entry = {**BOX_ENTRY, "action_bounds": bounds}
    with pytest.raises(ValueError, match=match) as info:
        policy_from_entry(entry, PENDULUM)
    assert "\n" not in str(info.value)


def test_entry_kind_must_fit_the_env():
    with pytest.raises(ValueError, match="discrete policy .* Pendulum-v1 has a Box action space"):
        policy_from_entry({k: v for k, v in BOX_ENTRY.items() if k != "action_bounds"},
                          PENDULUM)
    with pytest.raises(ValueError, match="Box policy .* CartPole-v1 has a Discrete"):
        policy_from_entry({**BOX_ENTRY, "trees": ["x2", "x1"]}, "CartPole-v1")
    with pytest.raises(ValueError, match="2 trees .* 1 action dimensions"):
        policy_from_entry({**BOX_ENTRY, "trees": ["x2", "x1"],
                           "action_bounds": [[-2.0, -2.0], [2.0, 2.0]]}, PENDULUM)
    assert action_bounds(np.array([[-1.0, 0.0], [1.0, 0.5]])) == ((-1.0, 0.0), (1.0, 0.5))


def test_random_forest_on_a_box_env_rolls_out():
    from torchrl.envs import GymEnv

    env = GymEnv(PENDULUM)
    forest = random_forest(env, seed=3)
    assert forest.n_outputs == 1 and forest.n_inputs == 3
    rollout = env.rollout(20, make_deterministic_actor(forest, env=env))
    assert rollout.batch_size == (20,) and (rollout["action"].abs() <= 2).all()
    population = random_forest(env, 4, seed=3)
    assert population.n_individuals == 4 and population.n_outputs == 1
    env.close()
