"""A Forest Q-actor inside a plain TorchRL DQN loop (Collector, replay buffer, DQNLoss, SoftUpdate).

One fixed population of K symbolic Q-functions trains on one CartPole env of [K, N] lanes: the
way to compose gp_torchrl's modules into other TorchRL code. `python scripts/example_dqn.py`
"""

import random

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, SoftUpdate

from gp_torchrl import Forest, formula_strings, make_lanes, make_pset, make_q_actor, parse_tree

torch.manual_seed(0)
random.seed(0)
K, N = 4, 8  # individuals, lanes each
env = make_lanes("CartPole-v1", K, N, seed=0)  # batch [K, N]; individual k owns lanes [k, :]
pset = make_pset(4, "gpdqn")
population = [[parse_tree("mul(x2, 0.1)", pset), parse_tree(f"add(mul(x3, {c}), x2)", pset)]
              for c in (0.1, 0.5, 1.0, 2.0)]  # A = 2 trees (Q-values of left, right)
forest = Forest(population, pset)
actor = make_q_actor(forest)  # "observation" [K, N, 4] -> "action_value" [K, N, 2], "action"
explore = EGreedyModule(env.full_action_spec["action"], eps_init=1.0, eps_end=0.05,
                        annealing_num_steps=2_000)
collector = Collector(env, TensorDictSequential(actor, explore), frames_per_batch=K * N * 8,
                      total_frames=K * N * 8 * 150, auto_register_policy_transforms=False)
buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(5_000), batch_size=64)  # steps [K]
loss = DQNLoss(actor, delay_value=True, loss_function="l2", reduction="none",
               action_space="categorical")
loss.make_value_estimator(gamma=0.99)
target = SoftUpdate(loss, tau=0.02)
optimizer = torch.optim.Adam(loss.parameters(), lr=1e-2)

for data in collector:  # [K, N, T]
    buffer.extend(data.permute(2, 1, 0).reshape(-1, K))  # [T * N, K]: rows never mix individuals
    explore.step(data.shape[-1])
    batch = buffer.sample().transpose(0, 1)  # [K, 64]
    per_individual = loss(batch)["loss"].mean(dim=1)  # [K]: each individual its own scale
    optimizer.zero_grad()
    per_individual.sum().backward()
    optimizer.step()
    target.step()
collector.shutdown()
forest.write_back()  # trained constants back into the trees
for individual in population:
    print(formula_strings(individual))
