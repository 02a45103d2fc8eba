"""DQN with a symbolic Q-function: TorchRL's dqn_cartpole recipe with linear trees as the network.

The shape of TorchRL's ``sota-implementations/dqn/dqn_cartpole.py``: a ``GymEnv`` (one-hot
actions) with ``RewardSum``, a ``QValueActor`` over the network, an ``EGreedyModule`` in a
``TensorDictSequential``, a ``Collector`` with initial random frames, a
``TensorDictReplayBuffer(LazyTensorStorage)``, ``DQNLoss`` with a delayed value network,
``HardUpdate`` and an ``update`` closure, greedy test episodes every ``--test-every`` frames.
The network line is the only difference from the recipe: ``linear_forest(env)`` (one tree per
action, ``c * x0 + ... + c * x3 + c``; ``--network mlp`` runs the recipe's MLP instead). At the
end the trained constants are written back into the trees (``forest.write_back()``) and the
formulas printed.

    python scripts/example_dqn_cartpole.py                  # 200k frames, the linear trees
    python scripts/example_dqn_cartpole.py --network mlp    # the recipe's MLP [120, 84]
    python scripts/example_dqn_cartpole.py --lr 1e-2 --buffer-size 100000 \
        --hard-update-freq 500 --anneal-lr                  # the tree's best probe (torchrl.md)
"""

from __future__ import annotations

import argparse
import random
import time

import numpy as np
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import GymEnv, RewardSum, TransformedEnv
from torchrl.modules import MLP, EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate

from gp_torchrl import BestTest, episode_returns, formula_strings, linear_forest


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add = parser.add_argument
    add("--network", choices=["tree", "mlp"], default="tree", help="linear trees or an MLP")
    add("--degree", type=int, default=2, help="linear_forest's degree: 1 linear, 2 quadratic")
    add("--seed", type=int, default=0, help="torch, random, numpy and the envs' seeds")
    add("--frames", type=int, default=200_000, help="training frames (env steps)")
    add("--frames-per-batch", type=int, default=100, help="frames per collector batch")
    add("--updates", type=int, default=10, help="gradient steps per collector batch")
    add("--init-random-frames", type=int, default=10_000, help="uniform-random first frames")
    add("--eps-start", type=float, default=1.0, help="epsilon-greedy's first epsilon")
    add("--eps-end", type=float, default=0.05, help="epsilon-greedy's last epsilon")
    add("--annealing-frames", type=int, default=100_000, help="frames epsilon anneals over")
    add("--buffer-size", type=int, default=10_000, help="replay capacity")
    add("--batch-size", type=int, default=128, help="replay sample size")
    add("--lr", type=float, default=2.5e-4, help="Adam's learning rate")
    add("--anneal-lr", action="store_true",
        help="the learning rate falls linearly to 0 over the training frames (as ppo's recipes)")
    add("--max-grad-norm", type=float, default=10.0, help="gradient clipping")
    add("--gamma", type=float, default=0.99, help="discount")
    add("--double-dqn", action="store_true", help="DQNLoss(double_dqn=True)")
    add("--hard-update-freq", type=int, default=50, help="updates between target copies")
    add("--test-every", type=int, default=20_000, help="frames between greedy tests")
    add("--test-episodes", type=int, default=5, help="greedy episodes per test")
    add("--keep-best", action="store_true",
        help="at the end, restore the constants of the best greedy test (a best checkpoint)")
    add("--final-episodes", type=int, default=0,
        help="then greedy episodes on a fresh env (seeded apart from the tests'): the final score")
    return parser.parse_args(argv)


def make_env(seed: int):
    env = TransformedEnv(GymEnv("CartPole-v1"), RewardSum())
    env.set_seed(seed)
    return env


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    random.seed(args.seed)
    env = make_env(args.seed)
    test_env = make_env(args.seed + 10_000)  # seeds apart from training's

    if args.network == "tree":
        network = linear_forest(env, degree=args.degree, seed=args.seed)  # [*, 4] -> [*, 2]
    else:
        network = MLP(in_features=4, out_features=2, num_cells=[120, 84])
    model = QValueActor(network, spec=env.full_action_spec, in_keys=["observation"])
    greedy = EGreedyModule(spec=model.spec, annealing_num_steps=args.annealing_frames,
                           eps_init=args.eps_start, eps_end=args.eps_end)
    collector = Collector(env, TensorDictSequential(model, greedy),
                          frames_per_batch=args.frames_per_batch, total_frames=args.frames,
                          init_random_frames=args.init_random_frames)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.buffer_size),
                                    batch_size=args.batch_size)
    loss_module = DQNLoss(value_network=model, loss_function="l2", delay_value=True,
                          double_dqn=args.double_dqn)
    loss_module.make_value_estimator(gamma=args.gamma)
    target = HardUpdate(loss_module, value_network_update_interval=args.hard_update_freq)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=args.lr)
    parameters = list(loss_module.parameters())

    def update(batch):
        loss = loss_module(batch)["loss"]
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(parameters, args.max_grad_norm)
        optimizer.step()
        target.step()
        return loss.detach()

    frames, next_test, tests, start = 0, args.test_every, [], time.time()
    best = BestTest(network)  # --keep-best: the constants of the best greedy test
    for data in collector:
        data = data.reshape(-1)
        frames += data.numel()
        buffer.extend(data)
        greedy.step(data.numel())
        if frames < args.init_random_frames:
            continue
        if args.anneal_lr:
            for group in optimizer.param_groups:
                group["lr"] = args.lr * max(0.0, 1.0 - frames / args.frames)
        for _ in range(args.updates):
            loss = update(buffer.sample())
        if frames >= next_test or frames >= args.frames:
            next_test += args.test_every
            returns = episode_returns(model, test_env, args.test_episodes)
            tests.append((frames, float(np.mean(returns))))
            best.offer(tests[-1][1])
            print(f"frames {frames:8d}  train/loss {loss.item():9.4f}  "
                  f"train/epsilon {greedy.eps.item():5.3f}  eval/greedy_return "
                  f"{tests[-1][1]:7.1f}  time/s {time.time() - start:6.0f}", flush=True)
    collector.shutdown()
    test_env.close()
    if args.keep_best and best.restore():
        print(f"kept the constants of the best greedy test ({best.score:.1f})", flush=True)
    final = None
    if args.final_episodes > 0:  # on an env seeded apart from training's and the tests'
        final_env = make_env(args.seed + 20_000)
        final = float(np.mean(episode_returns(model, final_env, args.final_episodes)))
        final_env.close()
        print(f"final/greedy_return {final:7.1f} over {args.final_episodes} fresh episodes")

    formulas = None
    if args.network == "tree":
        network.write_back()  # the trained constants into the trees: the formulas show them
        formulas = formula_strings(network.individuals[0])
        for a, formula in enumerate(formulas):
            print(f"Q(action {a}) = {formula}")
    return {"tests": tests, "formulas": formulas, "network": network, "final": final, "best": best}


if __name__ == "__main__":
    main()
