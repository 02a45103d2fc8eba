"""The Forest's TorchRL actors inside torchrl's DQN machinery, batched over individuals."""

import random

import numpy as np
import pytest
import torch
from deap import gp
from tensordict import TensorDict
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate

from gp_torchrl import Forest, make_policy_actor, make_pset, make_q_actor

N_INPUTS, K, B, A = 4, 5, 32, 3


def random_population(pset, k=K, a=A, seed=0, min_depth=2, max_depth=4):
    random.seed(seed)
    population = []
    while len(population) < k:
        trees = [gp.PrimitiveTree(gp.genHalfAndHalf(pset, min_depth, max_depth)) for _ in range(a)]
        # every individual needs at least one constant per tree to be trainable in these tests
        if all(any(node.name == "const" for node in tree) for tree in trees):
            population.append(trees)
    return population


def transitions(k=K, b=B, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(k, b, N_INPUTS, generator=g),
            "action": torch.randint(0, A, (k, b), generator=g),
            "next": {
                "observation": torch.randn(k, b, N_INPUTS, generator=g),
                "reward": torch.randn(k, b, 1, generator=g),
                "done": torch.zeros(k, b, 1, dtype=torch.bool),
                "terminated": torch.zeros(k, b, 1, dtype=torch.bool),
            },
        },
        [k, b],
    )


@pytest.fixture
def pset():
    return make_pset(N_INPUTS, "gpdqn")


def dqn_loss(forest):
    loss = DQNLoss(
        make_q_actor(forest, action_space="categorical"), delay_value=True, loss_function="l2",
        reduction="none", action_space="categorical",
    )
    loss.make_value_estimator(gamma=0.99)
    return loss


def target_constants(loss):
    return loss.target_value_network_params["module", "0", "module", "forest", "constants"]


def test_q_actor_writes_action_values_and_greedy_actions(pset):
    forest = Forest(random_population(pset), pset)
    actor = make_q_actor(forest, action_space="categorical")
    td = actor(TensorDict({"observation": torch.randn(K, B, N_INPUTS)}, [K, B]))
    assert td["action_value"].shape == (K, B, A)
    assert td["action"].shape == (K, B)
    assert torch.equal(td["action"], td["action_value"].argmax(-1))
    assert torch.equal(
        td["chosen_action_value"][..., 0],
        td["action_value"].gather(-1, td["action"][..., None])[..., 0],
    )


def test_dqn_loss_on_a_population_batch_trains_every_individual_independently(pset):
    forest = Forest(random_population(pset), pset)
    loss = dqn_loss(forest)
    td = transitions()
    per_sample = loss(td)["loss"]
    assert per_sample.shape == (K, B)
    # Sum over individuals: each individual's gradient has its own scale. The gradient of
    # individual k's loss must touch only row k of the constants.
    for k in range(K):
        forest.constants.grad = None
        per_sample[k].mean().backward(retain_graph=True)
        grad = forest.constants.grad
        others = torch.cat([grad[:k], grad[k + 1 :]])
        assert torch.count_nonzero(others) == 0
        assert torch.count_nonzero(grad[k]) > 0


def test_dqn_step_with_soft_update_moves_targets_by_tau(pset):
    forest = Forest(random_population(pset), pset)
    loss = dqn_loss(forest)
    tau = 0.1
    updater = SoftUpdate(loss, tau=tau)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-2)
    before_target = target_constants(loss).detach().clone()
    loss(transitions())["loss"].mean(-1).sum().backward()
    optimizer.step()
    online = forest.constants.detach().clone()
    assert not torch.equal(online, before_target)
    updater.step()
    expected = (1 - tau) * before_target + tau * online
    torch.testing.assert_close(target_constants(loss), expected)


def test_hard_update_copies_every_n_updates(pset):
    forest = Forest(random_population(pset), pset)
    loss = dqn_loss(forest)
    copy_every = 3
    # torchrl's HardUpdate copies when its counter reaches the interval and then restarts from
    # 0, i.e. once every interval + 1 calls: interval = copy_every - 1 copies every 3 updates.
    updater = HardUpdate(loss, value_network_update_interval=copy_every - 1)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-2)
    initial_target = target_constants(loss).detach().clone()
    for step in range(1, 7):
        optimizer.zero_grad()
        loss(transitions(seed=step))["loss"].mean(-1).sum().backward()
        optimizer.step()
        updater.step()
        if step % copy_every == 0:
            assert torch.equal(target_constants(loss), forest.constants.detach())
        elif step < copy_every:
            assert torch.equal(target_constants(loss), initial_target)
        else:
            assert not torch.equal(target_constants(loss), forest.constants.detach())


def test_fitting_a_fixed_regression_target_lowers_every_individuals_loss(pset):
    forest = Forest(random_population(pset, seed=1), pset)
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(B, N_INPUTS, generator=g)
    target = torch.randn(B, A, generator=g)
    optimizer = torch.optim.Adam([forest.constants], lr=2e-2)

    def per_individual_loss():
        return ((forest(obs, shared=True) - target) ** 2).mean(dim=(1, 2))  # [K]

    initial = per_individual_loss().detach()
    for _ in range(60):
        optimizer.zero_grad()
        per_individual_loss().sum().backward()
        optimizer.step()
    final = per_individual_loss().detach()
    assert torch.all(final < initial), (initial, final)


def test_training_one_individual_leaves_the_others_unchanged(pset):
    population = random_population(pset, seed=2)
    forest = Forest(population, pset)
    obs = torch.randn(B, N_INPUTS)
    before = forest(obs, shared=True).detach()
    optimizer = torch.optim.Adam([forest.constants], lr=1e-1)
    for _ in range(5):
        optimizer.zero_grad()
        forest(obs, shared=True)[2].pow(2).mean().backward()  # only individual 2's loss
        optimizer.step()
    after = forest(obs, shared=True).detach()
    unchanged = [k for k in range(K) if k != 2]
    assert torch.equal(after[unchanged], before[unchanged])
    assert not torch.equal(after[2], before[2])


def test_policy_actor_argmax_and_bool_tree(pset):
    forest = Forest(random_population(pset), pset)
    td = TensorDict({"observation": torch.randn(K, B, N_INPUTS)}, [K, B])
    out = make_policy_actor(forest)(td)
    assert torch.equal(out["action"], out["policy_output"].argmax(-1))

    bool_pset = make_pset(N_INPUTS, "small", output_type=bool)
    random.seed(3)
    individuals = [[gp.PrimitiveTree(gp.genHalfAndHalf(bool_pset, 1, 3))] for _ in range(K)]
    out = make_policy_actor(Forest(individuals, bool_pset))(td.clone())
    assert out["action"].shape == (K, B)
    assert torch.equal(out["action"], out["policy_output"][..., 0].long())
    assert set(out["action"].unique().tolist()) <= {0, 1}


def test_argmax_ties_go_to_the_lowest_index():
    from gp_torchrl import ArgmaxAction

    outputs = torch.tensor([[1.0, 3.0, 3.0], [2.0, 2.0, 2.0]])
    assert ArgmaxAction()(outputs).tolist() == [1, 0]


def test_argmax_on_numpy_arrays_gives_the_tensor_actions():
    """ArgmaxAction.numpy (the direct assessment loop's) equals forward: ties, NaN (the first
    NaN counts as the maximum in both), infinities, one bool output (non-zero, NaN included)."""
    from gp_torchrl import ArgmaxAction

    nan, inf = float("nan"), float("inf")
    several = np.array([[1.0, 3.0, 3.0], [2.0, 2.0, 2.0], [1.0, nan, 5.0], [nan, nan, 0.0],
                        [-inf, -inf, -inf], [inf, 0.0, inf], [0.5, -1.0, 0.25]], dtype=np.float32)
    single = np.array([[0.0], [1.0], [-0.0], [nan], [2.5], [-inf]], dtype=np.float32)
    for outputs in (several, single, several.reshape(7, 1, 3), several.astype(np.float64)):
        expected = ArgmaxAction()(torch.from_numpy(outputs))
        actions = ArgmaxAction.numpy(outputs)
        assert actions.dtype == np.int64
        assert actions.tolist() == expected.tolist()
