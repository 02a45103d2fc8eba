"""K symbolic Q-functions trained by DQN on ParallelEnv(K) CartPoles: plain TorchRL parts.

Env k of the ``ParallelEnv`` is bound to individual k of one population Forest. The collector
yields ``[K, T]`` batches; ``replay_rows`` turns them into ``[T, K]`` replay rows (a row never
mixes individuals), ``individual_major`` turns a sampled ``[B, K]`` back into the Forest's
``[K, B]``, and ``per_individual_loss`` reduces ``DQNLoss(reduction="none")``'s ``[K, B]`` to one
mean per individual, summed for backward (each individual on its own scale). Prints each
individual's mean training return and loss per iteration, then the trained formulas.

    python scripts/example_dqn.py            # --serial: SerialEnv instead of ParallelEnv
"""

import argparse
import random

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import GymEnv, ParallelEnv, RewardSum, SerialEnv, TransformedEnv
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, HardUpdate

from gp_torchrl import Forest, formula_strings, make_pset, make_q_actor, parse_tree
from gp_torchrl.trees.population import individual_major, per_individual_loss, replay_rows


def make_env():
    return GymEnv("CartPole-v1")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--serial", action="store_true", help="SerialEnv (one process)")
    parser.add_argument("--iterations", type=int, default=40)
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    random.seed(0)
    pset = make_pset(4, "gpdqn")
    # K = 4 individuals, A = 2 trees each (the Q-values of left and right)
    population = [[parse_tree("mul(x2, 0.1)", pset), parse_tree(f"add(mul(x3, {c}), x2)", pset)]
                  for c in (0.1, 0.5, 1.0, 2.0)]
    k, frames_per_batch = len(population), 4 * 64
    env_class = SerialEnv if args.serial else ParallelEnv
    env = TransformedEnv(env_class(k, make_env), RewardSum())  # batch [K]: env k, individual k
    env.set_seed(0)
    forest = Forest(population, pset)
    actor = make_q_actor(forest, env=env)  # one-hot actions, as the env's spec says
    greedy = EGreedyModule(spec=actor.spec, eps_init=1.0, eps_end=0.05,
                           annealing_num_steps=frames_per_batch * args.iterations // 2)
    collector = Collector(env, TensorDictSequential(actor, greedy),
                          frames_per_batch=frames_per_batch,
                          total_frames=frames_per_batch * args.iterations)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(5_000), batch_size=64)
    loss_module = DQNLoss(actor, delay_value=True, loss_function="l2", reduction="none")
    loss_module.make_value_estimator(gamma=0.99)
    target = HardUpdate(loss_module, value_network_update_interval=10)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=1e-2)
    returns = torch.full((k,), float("nan"))
    for i, data in enumerate(collector):  # [K, T]
        rows = replay_rows(data, k)  # [T, K]
        buffer.extend(rows)
        greedy.step(rows.numel())
        for _ in range(4):
            losses = per_individual_loss(loss_module(individual_major(buffer.sample())))  # [K]
            optimizer.zero_grad()
            losses.sum().backward()
            optimizer.step()
            target.step()
        # each individual's last finished episode (episodes span batches: nan until one ends)
        done = data["next", "done"][..., 0]  # [K, T]
        last = (done * torch.arange(done.shape[1])).argmax(dim=1)  # [K]
        ended = data["next", "episode_reward"][..., 0][torch.arange(k), last]
        returns = torch.where(done.any(dim=1), ended, returns)
        print(f"iteration {i:3d}  return " + " ".join(f"{r:6.1f}" for r in returns.tolist())
              + "  loss " + " ".join(f"{v:7.3f}" for v in losses.tolist()))
    collector.shutdown()  # (closes the env)
    forest.write_back()  # trained constants back into the trees
    for j, individual in enumerate(population):
        print(f"individual {j}: {formula_strings(individual)}")


if __name__ == "__main__":
    main()
