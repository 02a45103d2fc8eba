"""``algo=pg``: GP-DQN's loop with policy-gradient training (gp_torchrl/algorithms/pg.py).

The REINFORCE gradient of a known tree is the hand-computed one; K individuals trained in one
batch get the constants (and critics) each one gets trained alone on its own data, bit for bit;
a tiny CartPole run writes every output and counts its frames exactly; a SIGKILLed run resumes
to the uninterrupted run's outputs; bad values of the new keys are one-line errors.
"""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest
import torch
from conftest import assert_one_line_error, compose_cfg, stats_rows, train
from deap import gp
from tensordict import TensorDict
from test_reliability import assert_kill_resumes, stats_without_wall

from gp_torchrl import make_pset, parse_tree
from gp_torchrl.algorithms.pg import PGLearner, PGSettings, train_population_pg
from gp_torchrl.rl.envs import make_lanes, reseed
from gp_torchrl.run.config import ConfigError
from gp_torchrl.run.experiment import run, validate
from gp_torchrl.trees.evolution import init_population
from gp_torchrl.trees.forest import Forest

# a tiny run (about 0.1 s a generation) with updates inside every generation's training
PG_RUN = [
    "algo=pg", "evolution.mu=4", "evolution.lambda_=4", "evolution.generations=8",
    "algo.train_episodes=2", "algo.eval_episodes=2", "algo.lanes_per_individual=2",
    "algo.pg.steps_per_batch=8", "env.max_episode_steps=40", "final_eval_episodes=3",
    "progress=false",
    "final_validation.candidates=0",  # (cartpole_pg.yaml's: its record's wall_s is not a byte)
]


def batch(observation, action, reward, terminated, next_observation) -> TensorDict:
    """``[K, N, T]`` transitions as the direct loop gives them (done = terminated here)."""
    k, n, t = reward.shape
    done = terminated.clone()
    return TensorDict({
        "observation": observation, "action": action,
        "next": TensorDict({"observation": next_observation, "reward": reward[..., None],
                            "done": done[..., None], "terminated": terminated[..., None]},
                           batch_size=[k, n, t]),
    }, batch_size=[k, n, t])


def test_reinforce_gradient_of_a_known_tree_equals_the_hand_computation():
    pset = make_pset(2, "gpdqn")
    c = 0.5
    trees = [parse_tree(f"mul({c}, x0)", pset), parse_tree("x1", pset)]  # logits c*x0, x1
    obs = torch.tensor([[0.3, -0.2], [1.0, 0.4], [-0.7, 0.9]])
    action = torch.tensor([0, 1, 0])
    reward = torch.tensor([1.0, 0.5, 2.0])
    terminated = torch.tensor([False, False, True])
    data = batch(obs[None, None], action[None, None], reward[None, None],
                 terminated[None, None], torch.roll(obs, -1, 0)[None, None])
    # linear critic at 0 (its first baseline), lambda 1: the advantage is the return-to-go
    settings = PGSettings(loss="reinforce", gamma=0.9, gae_lambda=1.0, critic_hidden=0,
                          normalize_advantage=False, grad_clip=1e9, lr=0.01)
    learner = PGLearner([trees], pset, 1, 2, 2, settings)
    learner.learn(data, torch.ones(1, 1, 3, dtype=torch.bool))

    returns = [1.0 + 0.9 * 0.5 + 0.81 * 2.0, 0.5 + 0.9 * 2.0, 2.0]
    grad = 0.0
    for (x0, x1), a, g in zip(obs.tolist(), action.tolist(), returns, strict=True):
        p0 = math.exp(c * x0) / (math.exp(c * x0) + math.exp(x1))
        # d/dc of -log pi(a|s) * G: -(1[a = 0] - p0) * x0 * G; the mean over the 3 samples
        grad += -((a == 0) - p0) * x0 * g / 3
    assert learner.forest.constants.grad[0, 0].item() == pytest.approx(grad, rel=1e-5)
    # Adam's first step moves the constant by lr against the gradient's sign
    assert learner.forest.constants[0, 0].item() == pytest.approx(c - 0.01 * np.sign(grad),
                                                                  abs=1e-6)
    assert learner.updates == 1


def test_box_reinforce_gradient_of_a_known_tree_equals_the_hand_computation():
    """Box actions: the tree's output is the mean of a Gaussian of learned log-std."""
    pset = make_pset(2, "gpdqn")
    c, low, high = 0.5, (-2.0,), (2.0,)
    trees = [parse_tree(f"mul({c}, x0)", pset)]  # mean c*x0, std 0.5 * 2 (half-range) = 1
    obs = torch.tensor([[0.3, -0.2], [1.0, 0.4], [-0.7, 0.9]])
    action = torch.tensor([[0.8], [-0.1], [2.5]])  # (a sample beyond the bounds counts as is)
    reward = torch.tensor([1.0, 0.5, 2.0])
    terminated = torch.tensor([False, False, True])
    data = batch(obs[None, None], action[None, None], reward[None, None],
                 terminated[None, None], torch.roll(obs, -1, 0)[None, None])
    settings = PGSettings(loss="reinforce", gamma=0.9, gae_lambda=1.0, critic_hidden=0,
                          normalize_advantage=False, grad_clip=1e9, lr=0.01, init_std=0.5)
    learner = PGLearner([trees], pset, 1, 2, 1, settings, bounds=(low, high))
    assert learner.head.log_std.shape == (1, 1)
    learner.learn(data, torch.ones(1, 1, 3, dtype=torch.bool))

    returns = [1.0 + 0.9 * 0.5 + 0.81 * 2.0, 0.5 + 0.9 * 2.0, 2.0]
    sigma = 1.0
    grad_c = grad_log_std = 0.0
    for (x0, _), (a,), g in zip(obs.tolist(), action.tolist(), returns, strict=True):
        z = (a - c * x0) / sigma
        # -log pi = z^2 / 2 + log sigma + const: d/dc = -z x0 / sigma, d/dlog_std = 1 - z^2
        grad_c += -z * x0 / sigma * g / 3
        grad_log_std += (1 - z * z) * g / 3
    assert learner.forest.constants.grad[0, 0].item() == pytest.approx(grad_c, rel=1e-5)
    assert learner.head.log_std.grad[0, 0].item() == pytest.approx(grad_log_std, rel=1e-5)
    # the env gets the samples clipped to the bounds
    np.testing.assert_array_equal(learner.to_env(action[None]),
                                  np.array([[[0.8], [-0.1], [2.0]]], dtype=np.float32))


def test_box_k_individuals_at_once_train_as_each_alone_and_sample_in_the_bounds_shape():
    pset = make_pset(3, "gpdqn")
    random.seed(4)
    population = init_population(pset, 6, 1, min_depth=2, max_depth=3)
    settings = PGSettings(loss="ppo", epochs=2, minibatches=2, grad_clip=0.05, critic_hidden=4)
    g = torch.Generator().manual_seed(0)
    k, n, t = len(population), 4, 16
    data = batch(torch.randn(k, n, t, 3, generator=g), torch.randn(k, n, t, 1, generator=g),
                 torch.rand(k, n, t, generator=g), torch.rand(k, n, t, generator=g) < 0.1,
                 torch.randn(k, n, t, 3, generator=g))
    counted = torch.rand(k, n, t, generator=g) < 0.8

    def trained(individuals, rows):
        torch.manual_seed(5)
        learner = PGLearner([[gp.PrimitiveTree(list(t)) for t in ind] for ind in individuals],
                            pset, len(individuals), 3, 1, settings, bounds=((-2.0,), (2.0,)))
        learner.learn(data[rows].clone(), counted[rows])
        return learner

    together = trained(population, slice(None))
    sample = together.sampler(n)(np.zeros((k * n, 3), dtype=np.float32))
    assert sample.shape == (k, n, 1) and sample.dtype == torch.float32
    for i, ind in enumerate(population):
        alone = trained([ind], slice(i, i + 1))
        width = Forest([ind], pset).n_constants[0]
        assert torch.equal(together.forest.constants.detach()[i, :width],
                           alone.forest.constants.detach()[0, :width]), i
        assert torch.equal(together.head.log_std.detach()[i], alone.head.log_std.detach()[0])


def test_a_tiny_pendulum_run_writes_a_clipped_formula(tmp_path):
    cfg = compose_cfg([*PG_RUN, "env.id=Pendulum-v1", "evolution.generations=2"])
    run(cfg, tmp_path / "run")
    best = json.loads((tmp_path / "run" / "best.json").read_text())
    assert best["algo"] == "pg" and best["env"] == "Pendulum-v1" and len(best["trees"]) == 1
    assert best["action_bounds"] == [[-2.0], [2.0]] and best["formula"][0].startswith("clip(")
    assert -2000 < best["return_mean"] < 0


def random_batch(k: int, n: int, t: int, seed: int) -> tuple[TensorDict, torch.Tensor]:
    """Made-up CartPole-shaped transitions, different for every individual, some uncounted."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(k, n, t, 4, generator=g)
    data = batch(obs, torch.randint(0, 2, (k, n, t), generator=g),
                 torch.rand(k, n, t, generator=g), torch.rand(k, n, t, generator=g) < 0.1,
                 torch.randn(k, n, t, 4, generator=g))
    return data, torch.rand(k, n, t, generator=g) < 0.8


@pytest.mark.parametrize("loss", ["reinforce", "ppo"])
def test_training_k_individuals_at_once_equals_training_each_alone(loss):
    pset = make_pset(4, "gpdqn")
    random.seed(3)
    population = init_population(pset, 12, 2, min_depth=2, max_depth=4)
    epochs, minibatches = (1, 1) if loss == "reinforce" else (3, 2)
    # grad_clip small: the clipping is active; two batches: Adam's state carries over
    settings = PGSettings(loss=loss, epochs=epochs, minibatches=minibatches, grad_clip=0.05,
                          critic_hidden=8, entropy_coeff=0.01 if loss == "ppo" else 0.0)
    # 4 lanes x 16 steps: every individual's rows (64, a minibatch 32) fill whole SIMD blocks;
    # the Forest's autograd forward of dif (a sigmoid) rounds differently in a block's tail,
    # so with other counts an individual's outputs can differ in the last bit with K
    batches = [random_batch(len(population), 4, 16, seed) for seed in (0, 1)]

    def trained(individuals, rows):
        torch.manual_seed(5)  # the critic's draw, the minibatches' order
        learner = PGLearner([[gp.PrimitiveTree(list(t)) for t in ind] for ind in individuals],
                            pset, len(individuals), 4, 2, settings)
        for data, counted in batches:
            learner.learn(data[rows].clone(), counted[rows])
        return learner

    together = trained(population, slice(None))
    before = Forest(population, pset).constants.detach()
    assert not torch.equal(together.forest.constants.detach(), before)  # it moved
    for k, ind in enumerate(population):
        alone = trained([ind], slice(k, k + 1))
        width = Forest([ind], pset).n_constants[0]
        assert torch.equal(together.forest.constants.detach()[k, :width],
                           alone.forest.constants.detach()[0, :width]), k
        for mine, its in zip(together.critic.rows(), alone.critic.rows(), strict=True):
            assert torch.equal(mine.detach()[k], its.detach()[0]), k


def test_training_runs_exactly_its_episodes_and_learns_cartpole_constants():
    pset = make_pset(4, "gpdqn")
    random.seed(0)
    torch.manual_seed(0)
    population = init_population(pset, 5, 2, min_depth=1, max_depth=3)
    before = [[str(t) for t in ind] for ind in population]
    env = make_lanes("CartPole-v1", 5, 3, seed=0, max_episode_steps=50)
    reseed(env, 1)
    result = train_population_pg(population, pset, env, train_episodes=7,
                                 settings=PGSettings(steps_per_batch=8), n_inputs=4,
                                 n_actions=2)
    assert result.episodes == 5 * 7
    assert result.returns.shape == (5, 7) and not result.returns.isnan().any()
    # frames: every counted step, one reward of 1 each on CartPole
    assert result.frames == int(result.returns.sum())
    assert result.updates > 0 and not result.diverged.any()
    assert [[str(t) for t in ind] for ind in population] != before  # Lamarckian write-back


def test_a_tiny_cartpole_run_writes_every_output_and_counts_its_frames(tmp_path):
    cfg = compose_cfg([*PG_RUN, "evolution.generations=2"])
    run(cfg, tmp_path / "run")
    folder = tmp_path / "run"
    for name in ("stats.csv", "pareto.json", "best.json", "checkpoint.json"):
        assert (folder / name).stat().st_size > 0, name
    rows = stats_rows(folder)
    # mu * (M + E) at generation 0, then lambda * (M + E) per generation
    assert [int(r["episodes"]) for r in rows] == [16, 32, 48]
    frames = [int(r["frames"]) for r in rows]
    assert frames == sorted(frames) and frames[0] > 0
    best = json.loads((folder / "best.json").read_text())
    assert best["algo"] == "pg" and best["env"] == "CartPole-v1"
    assert best["episodes"] == 3 and len(best["trees"]) == 2
    checkpoint = json.loads((folder / "checkpoint.json").read_text())
    assert checkpoint["totals"]["frames"] == frames[-1]
    # the same seed, the same files
    run(cfg, tmp_path / "again")
    for name in ("pareto.json", "best.json"):
        assert (tmp_path / "again" / name).read_bytes() == (folder / name).read_bytes(), name
    assert stats_without_wall(tmp_path / "again") == stats_without_wall(folder)


@pytest.mark.slow
def test_a_killed_pg_run_resumes_to_the_uninterrupted_outputs(tmp_path):
    for loss in ("reinforce", "ppo"):
        overrides = [*PG_RUN, f"algo.pg.loss={loss}",
                     *(["algo.pg.epochs=2", "algo.pg.minibatches=2"] if loss == "ppo" else [])]
        assert_kill_resumes(tmp_path / loss, overrides, generations=8)


BAD_VALUES = {
    "algo.pg.loss=a2c": "algo.pg.loss",
    "algo.pg.epochs=3": "needs algo.pg.loss=ppo",
    "algo.pg.clip_epsilon=0": "algo.pg.clip_epsilon",
    "algo.pg.gae_lambda=1.5": "algo.pg.gae_lambda",
    "algo.pg.steps_per_batch=0": "algo.pg.steps_per_batch",
    "algo.pg.critic_hidden=-1": "algo.pg.critic_hidden",
    "algo.pg.init_std=0": "algo.pg.init_std",
}


@pytest.mark.parametrize("override", list(BAD_VALUES))
def test_bad_values_of_the_new_keys_are_refused_in_one_line(override):
    with pytest.raises(ConfigError) as error:
        validate(compose_cfg([*PG_RUN, *override.split()]))
    message = str(error.value)
    assert BAD_VALUES[override] in message and "\n" not in message, message


@pytest.mark.slow
def test_a_bad_pg_key_from_the_command_line_is_one_line_and_writes_nothing(tmp_path):
    done = train(tmp_path / "run", [*PG_RUN, "algo.pg.loss=a2c"], ok=False, timeout=120)
    assert_one_line_error(done, "algo.pg.loss")
    assert not (tmp_path / "run").exists()
