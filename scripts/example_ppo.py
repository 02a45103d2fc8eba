"""PPO with a symbolic policy: TorchRL's PPO recipe with linear trees as the actor's logits.

The shape of TorchRL's ``sota-implementations/ppo``: an env with ``RewardSum``, a
``ProbabilisticActor`` (here over the logits of ``linear_forest(env)``: one tree per action,
``c * x0 + ... + c * x{n-1} + c``), a ``ValueOperator`` critic (a small MLP: the critic is only
needed while training), a ``Collector``, a replay buffer that samples each batch without
replacement, ``GAE``, ``ClipPPOLoss`` and an ``update`` closure. Greedy (mode of the
distribution) test episodes every ``--test-every`` frames; at the end the trained constants
are written back into the trees (``forest.write_back()``) and the formulas printed.

    python scripts/example_ppo.py                                   # CartPole-v1, 300k frames
    python scripts/example_ppo.py --env LunarLander-v3 --seed 1 --frames 2998272 --num-envs 16 \
        --frames-per-batch 16384 --mini-batch 1024 --gamma 0.999 --gae-lambda 0.98 \
        --test-every 100000 --keep-best --final-episodes 100 --temperature-end 0.1 \
        --temperature-from 0.5

``--temperature-end`` anneals the sampling temperature of the logits, so that the policy PPO
trains becomes the greedy one that the tests play (docs/torchrl.md).
"""

from __future__ import annotations

import argparse
import random
import time

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import (
    GymEnv,
    GymWrapper,
    RewardSum,
    TransformedEnv,
)
from torchrl.modules import MLP, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from gp_torchrl import (
    BestTest,
    episode_returns,
    formula_strings,
    linear_forest,
    make_probabilistic_actor,
)


class Temperature(torch.nn.Module):
    """``logits / value``: the sampling temperature of a categorical actor (no parameter)."""

    def __init__(self):
        super().__init__()
        self.value = 1.0

    def forward(self, logits: torch.Tensor) -> torch.Tensor:
        return logits / self.value


def temperature_at(progress: float, end: float, start: float = 0.0) -> float:
    """The sampling temperature at ``progress`` (the share of training done): 1 until
    ``start``, then falling geometrically to ``end`` at the end of training."""
    return end ** max(0.0, (progress - start) / (1.0 - start))


def make_actor(forest, env, temperature: Temperature | None):
    """The tree logits' ``ProbabilisticActor``; with ``temperature``, the logits pass through
    it first (TorchRL's ``OneHotCategorical`` or ``Categorical``, as the env's spec says)."""
    plain = make_probabilistic_actor(forest, env=env)
    if temperature is None:
        return plain
    logits = TensorDictSequential(  # the plain actor's logits module, then the temperature
        plain.module[0], TensorDictModule(temperature, in_keys=["logits"], out_keys=["logits"]))
    return ProbabilisticActor(logits, in_keys=["logits"], out_keys=["action"],
                              spec=plain.spec["action"],
                              distribution_class=plain.module[1].distribution_class,
                              return_log_prob=True)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add = parser.add_argument
    add("--env", default="CartPole-v1", help="a Gymnasium id with Discrete actions")
    add("--seed", type=int, default=0, help="torch, random, numpy and the envs' seeds")
    add("--frames", type=int, default=300_000, help="training frames (env steps)")
    add("--num-envs", type=int, default=8, help="vectorised training envs (one GymEnv)")
    add("--frames-per-batch", type=int, default=1024, help="frames per collector batch")
    add("--mini-batch", type=int, default=256, help="PPO minibatch size")
    add("--epochs", type=int, default=4, help="PPO epochs per batch")
    add("--gamma", type=float, default=0.99, help="discount")
    add("--gae-lambda", type=float, default=0.95, help="GAE's lambda")
    add("--clip", type=float, default=0.2, help="ClipPPOLoss's clip_epsilon")
    add("--entropy", type=float, default=0.0, help="entropy bonus coefficient")
    add("--temperature-end", type=float, default=1.0,
        help="the sampled policy's logits are divided by a temperature annealed geometrically "
             "from 1 to this over training (1: off); the greedy action does not depend on it, "
             "so a low end trains the policy that the greedy tests play")
    add("--temperature-from", type=float, default=0.0,
        help="the share of training before the temperature starts to fall (it is 1 until then)")
    add("--lr-actor", type=float, default=1e-2, help="Adam's lr of the tree constants")
    add("--lr-critic", type=float, default=1e-3, help="Adam's lr of the critic MLP")
    add("--critic-cells", type=int, nargs="+", default=[64, 64], help="critic hidden sizes")
    add("--max-grad-norm", type=float, default=0.5, help="gradient clipping")
    add("--test-every", type=int, default=50_000, help="frames between greedy tests")
    add("--test-episodes", type=int, default=10, help="greedy episodes per test")
    add("--keep-best", action="store_true",
        help="at the end, restore the constants of the best greedy test (a best checkpoint)")
    add("--final-episodes", type=int, default=0,
        help="then greedy episodes on a fresh env (seeded apart from the tests'): the final score")
    add("--final-sampled", action="store_true",
        help="also score the sampled policy (its actions drawn, as in training) on as many")
    return parser.parse_args(argv)


def make_env(env_id: str, num_envs: int, seed: int):
    """``num_envs`` > 1: one in-process gymnasium ``SyncVectorEnv`` (autoreset ``DISABLED``:
    TorchRL resets the done lanes itself) through ``GymWrapper``; else a ``GymEnv``."""
    if num_envs > 1:
        base = GymWrapper(gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="sync",
                                       vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED}))
    else:
        base = GymEnv(env_id)
    env = TransformedEnv(base, RewardSum())
    env.set_seed(seed)
    return env


def main(argv=None) -> dict:
    args = parse_args(argv)
    if not 0 < args.temperature_end <= 1:
        raise SystemExit(f"error: --temperature-end must be in (0, 1], got {args.temperature_end}")
    if not 0 <= args.temperature_from < 1:
        raise SystemExit(f"error: --temperature-from must be in [0, 1), got "
                         f"{args.temperature_from}")
    torch.manual_seed(args.seed)
    random.seed(args.seed)
    train_env = make_env(args.env, args.num_envs, args.seed)
    test_env = make_env(args.env, 1, args.seed + 10_000)  # seeds apart from training's

    forest = linear_forest(train_env, seed=args.seed)  # [*batch, n_inputs] -> [*batch, A]
    temperature = Temperature() if args.temperature_end < 1 else None
    actor = make_actor(forest, train_env, temperature)  # logits -> (OneHot)Categorical
    n_inputs = train_env.observation_spec["observation"].shape[-1]
    critic = ValueOperator(MLP(in_features=n_inputs, out_features=1,
                               num_cells=args.critic_cells), in_keys=["observation"])

    collector = Collector(train_env, actor, frames_per_batch=args.frames_per_batch,
                          total_frames=args.frames)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.frames_per_batch),
                                    sampler=SamplerWithoutReplacement(),
                                    batch_size=args.mini_batch)
    advantage = GAE(gamma=args.gamma, lmbda=args.gae_lambda, value_network=critic,
                    average_gae=False)
    loss_module = ClipPPOLoss(actor, critic, clip_epsilon=args.clip,
                              entropy_coeff=args.entropy, critic_coeff=1.0,
                              loss_critic_type="smooth_l1", normalize_advantage=True)
    optimizer = torch.optim.Adam([
        {"params": list(actor.parameters()), "lr": args.lr_actor},
        {"params": list(critic.parameters()), "lr": args.lr_critic},
    ], eps=1e-5)
    base_lrs = [group["lr"] for group in optimizer.param_groups]
    parameters = list(loss_module.parameters())

    def update(batch, progress: float):
        for group, lr in zip(optimizer.param_groups, base_lrs, strict=True):
            group["lr"] = lr * (1.0 - progress)  # linear annealing, as the recipe does
        loss = loss_module(batch)
        total = loss["loss_objective"] + loss["loss_critic"] + loss.get("loss_entropy", 0.0)
        optimizer.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(parameters, args.max_grad_norm)
        optimizer.step()
        return loss.detach()

    frames, next_test, tests, start = 0, args.test_every, [], time.time()
    best = BestTest(forest)  # --keep-best: the constants of the best greedy test
    for data in collector:
        frames += data.numel()
        done = data["next", "done"].squeeze(-1)
        train_return = data["next", "episode_reward"].squeeze(-1)[done]
        for _ in range(args.epochs):
            with torch.no_grad():
                advantage(data)  # recomputed each epoch with the current critic
            buffer.extend(data.reshape(-1))
            for batch in buffer:
                loss = update(batch, frames / args.frames)
        if temperature is not None:  # for the next batch: its samples and their log-probs
            temperature.value = temperature_at(frames / args.frames, args.temperature_end,
                                               args.temperature_from)
        line = (f"frames {frames:8d}  train/return "
                f"{train_return.mean().item() if done.any() else float('nan'):7.1f}  "
                f"train/loss_objective {loss['loss_objective'].item():7.4f}  "
                f"time/s {time.time() - start:6.0f}")
        if frames >= next_test or frames >= args.frames:
            next_test += args.test_every
            returns = episode_returns(actor, test_env, args.test_episodes)
            tests.append((frames, float(np.mean(returns))))
            best.offer(tests[-1][1])
            line += f"  eval/greedy_return {tests[-1][1]:7.1f}"
        print(line, flush=True)
    collector.shutdown()
    test_env.close()
    if args.keep_best and best.restore():
        print(f"kept the constants of the best greedy test ({best.score:.1f})", flush=True)
    final = sampled = None
    if args.final_episodes > 0:  # on an env seeded apart from training's and the tests'
        final_env = make_env(args.env, 1, args.seed + 20_000)
        final = float(np.mean(episode_returns(actor, final_env, args.final_episodes)))
        print(f"final/greedy_return {final:7.1f} over {args.final_episodes} fresh episodes")
        if args.final_sampled:
            sampled = float(np.mean(episode_returns(actor, final_env, args.final_episodes,
                                                    greedy=False)))
            print(f"final/sampled_return {sampled:7.1f} over {args.final_episodes} more episodes")
        final_env.close()

    forest.write_back()  # the trained constants into the trees: their formulas now show them
    formulas = formula_strings(forest.individuals[0])
    for a, formula in enumerate(formulas):
        print(f"logit {a} = {formula}")
    return {"tests": tests, "formulas": formulas, "forest": forest, "final": final,
            "sampled": sampled, "best": best, "temperature": temperature}


if __name__ == "__main__":
    main()
