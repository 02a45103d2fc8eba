"""The Forest as a drop-in part of other people's TorchRL code (issue 21).

* A DQN loop in the shape of TorchRL's ``sota-implementations/dqn/dqn_cartpole.py`` (GymEnv with
  its default one-hot actions, QValueActor, EGreedyModule, Collector, TensorDictReplayBuffer,
  DQNLoss, HardUpdate) runs with an MLP and with a Forest, the network line the only change;
  the same for K = 2 individuals on SerialEnv(2) (gp_torchrl.trees.population's reshapes).
* One-hot and categorical envs apply the argmax action; a 2-D input a population could read two
  ways is an error; torch.compile(fullgraph=True) equals eager; the state dict describes its
  trees (refused by other trees, enough to rebuild the Forest); the logits module trains under
  ClipPPOLoss; the README's "Use it in your TorchRL code" snippets run.
"""

from __future__ import annotations

import re
import runpy
from pathlib import Path

import gymnasium as gym
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Composite, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import GymEnv, SerialEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, EGreedyModule, QValueActor, ValueOperator
from torchrl.objectives import ClipPPOLoss, DQNLoss, HardUpdate
from torchrl.objectives.value import GAE

from gp_torchrl import BestTest, Forest, make_pset, parse_tree
from gp_torchrl.rl.actors import make_policy_actor, make_probabilistic_actor, make_q_actor
from gp_torchrl.trees.population import (
    individual_major,
    linear_forest,
    per_individual_loss,
    random_forest,
    replay_rows,
)

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "CartPole-v1"


def _env(seed=0, **kwargs):
    env = GymEnv(ENV_ID, **kwargs)
    env.set_seed(seed)
    return env


# --- the dqn_cartpole recipe: the network line is the only difference -----------------------------
NETWORKS = {
    "mlp": lambda env: MLP(in_features=4, out_features=2, num_cells=[16]),
    "forest": lambda env: random_forest(env, seed=1),  # single=True: [*batch, 4] -> [*batch, 2]
}


def dqn_recipe(make_network, frames=192, frames_per_batch=32) -> tuple[list[float], object]:
    """dqn_cartpole.py's parts in its order, a tiny budget; returns the losses and the net."""
    torch.manual_seed(0)
    env = _env()
    network = make_network(env)
    model = QValueActor(network, spec=Composite(action=env.full_action_spec["action"]),
                        in_keys=["observation"])
    greedy = EGreedyModule(spec=model.spec, annealing_num_steps=frames, eps_init=1.0,
                           eps_end=0.05)
    collector = Collector(env, TensorDictSequential(model, greedy),
                          frames_per_batch=frames_per_batch, total_frames=frames)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(1_000), batch_size=32)
    loss_module = DQNLoss(value_network=model, loss_function="l2", delay_value=True)
    loss_module.make_value_estimator(gamma=0.99)
    target = HardUpdate(loss_module, value_network_update_interval=2)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=1e-2)
    losses = []
    for data in collector:
        data = data.reshape(-1)
        buffer.extend(data)
        greedy.step(data.numel())
        q_loss = loss_module(buffer.sample())["loss"]
        optimizer.zero_grad()
        q_loss.backward()
        optimizer.step()
        target.step()
        losses.append(q_loss.item())
    collector.shutdown()
    return losses, network


@pytest.mark.parametrize("name", list(NETWORKS))
def test_dqn_cartpole_recipe_runs_with_an_mlp_or_a_forest(name):
    before = [p.detach().clone() for p in NETWORKS[name](_env()).parameters()]
    losses, network = dqn_recipe(NETWORKS[name])
    assert len(losses) == 6 and all(torch.isfinite(torch.tensor(losses)))
    after = list(network.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))  # trained


POPULATION_NETWORKS = {
    "mlp": lambda env: MLP(in_features=4, out_features=2, num_cells=[16]),  # K as a batch dim
    "forest": lambda env: random_forest(env, 2, seed=1),  # env k -> individual k
}


def population_recipe(make_network, k=2, frames=128, frames_per_batch=32):
    """The recipe for K individuals on SerialEnv(K): replay rows [T, K], per-individual loss."""
    torch.manual_seed(0)
    env = SerialEnv(k, lambda: GymEnv(ENV_ID))
    env.set_seed(0)
    network = make_network(env)
    model = make_q_actor(network, env=env)  # the action encoding from env's spec (one-hot)
    greedy = EGreedyModule(spec=model.spec, annealing_num_steps=frames, eps_init=1.0,
                           eps_end=0.05)
    collector = Collector(env, TensorDictSequential(model, greedy),
                          frames_per_batch=frames_per_batch, total_frames=frames)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(1_000), batch_size=16)
    loss_module = DQNLoss(value_network=model, loss_function="l2", delay_value=True,
                          reduction="none")
    loss_module.make_value_estimator(gamma=0.99)
    target = HardUpdate(loss_module, value_network_update_interval=2)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=1e-2)
    losses = []
    for data in collector:  # [K, T]
        rows = replay_rows(data, k)  # [T, K]: a row never mixes individuals' places
        buffer.extend(rows)
        greedy.step(rows.numel())
        batch = individual_major(buffer.sample())  # [K, 16]
        assert batch.batch_size == (k, 16)
        per_individual = per_individual_loss(loss_module(batch))  # [K]
        optimizer.zero_grad()
        per_individual.sum().backward()
        optimizer.step()
        target.step()
        losses.append(per_individual.detach())
    with torch.no_grad():
        acted = model(env.reset())  # [K]: env k's first observation, its Q-values and action
    env.close()
    return torch.stack(losses), network, data, acted


@pytest.mark.parametrize("name", list(POPULATION_NETWORKS))
def test_population_recipe_on_serial_env(name):
    losses, network, data, acted = population_recipe(POPULATION_NETWORKS[name])
    assert losses.shape == (4, 2) and torch.isfinite(losses).all()
    assert data.batch_size == (2, 16)  # [K, T] from SerialEnv(2)
    if name == "forest":
        # individual k acted on env k: its action values are its own trees' on env k's states
        network.write_back()
        with torch.no_grad():
            for k in range(2):
                alone = Forest([network.individuals[k]], network.pset, single=True)
                assert torch.equal(alone(acted["observation"][k]), acted["action_value"][k])


def test_replay_rows_keep_each_individual_in_its_column():
    from tensordict import TensorDict

    k, lanes, t = 3, 2, 4
    ids = torch.arange(k).view(k, 1, 1).expand(k, lanes, t)
    data = TensorDict({"who": ids, "step": torch.arange(t).expand(k, lanes, t)}, [k, lanes, t])
    rows = replay_rows(data, k)
    assert rows.batch_size == (t * lanes, k)
    assert torch.equal(rows["who"], torch.arange(k).expand(t * lanes, k))
    assert torch.equal(rows["step"][:, 0], torch.arange(t).repeat_interleave(lanes))
    assert torch.equal(individual_major(rows)["who"][1], torch.ones(t * lanes, dtype=torch.long))
    loss = torch.tensor([[1.0, 3.0], [2.0, 2.0], [0.0, 4.0]])
    assert per_individual_loss(TensorDict({"loss": loss}, [3])).tolist() == [2.0, 2.0, 2.0]
    with pytest.raises(ValueError, match="K=3"):
        replay_rows(data[:2], k)
    with pytest.raises(ValueError, match="reduction='none'"):
        per_individual_loss(loss.mean(1))


# --- action encodings: the action applied is the argmax ---------------------------------------
@pytest.mark.parametrize("categorical", [False, True], ids=["one_hot", "categorical"])
def test_actions_applied_are_the_argmax(categorical):
    env = _env(seed=3, categorical_action_encoding=categorical)
    pset = make_pset(4, "gpdqn")
    # Q(left) = -x2 - x3, Q(right) = x2 + x3: pushes towards the pole's lean (balances a while)
    trees = [parse_tree("sub(mul(x2, -1.0), x3)", pset), parse_tree("add(x2, x3)", pset)]
    forest = Forest([trees], pset, single=True)
    reference = gym.make(ENV_ID).unwrapped
    reference.reset(seed=0)
    for actor in (make_q_actor(forest, env=env), make_policy_actor(forest, env=env)):
        rollout = env.rollout(20, actor)
        action = rollout["action"]
        if categorical:
            assert action.shape == (20,) and action.dtype == torch.int64
            index = action
        else:
            assert action.shape == (20, 2) and set(action.sum(-1).tolist()) == {1}
            index = action.argmax(-1)
        outputs = rollout.get("action_value", None)
        if outputs is None:
            outputs = rollout["policy_output"]
        assert torch.equal(index, outputs.argmax(-1))
        assert 0 < int(index.sum()) < 20  # both actions occur
        for step in range(rollout.shape[0]):  # the env did what the argmax said
            reference.state = rollout["observation"][step].double().numpy()
            obs, *_ = reference.step(int(index[step]))
            assert torch.allclose(rollout["next", "observation"][step], torch.as_tensor(obs),
                                  atol=1e-5)
    with pytest.raises(ValueError, match="but the action spec is"):
        make_q_actor(forest, env=env, action_space="one_hot" if categorical else "categorical")
    with pytest.raises(ValueError, match="action encoding is unknown"):
        make_q_actor(forest)
    with pytest.raises(ValueError, match="needs env batch size"):
        make_q_actor(random_forest(env, 3), env=env)


# --- shapes: batch-first single, population, the ambiguous 2-D input ---------------------------
def test_single_is_batch_first_and_a_2d_population_input_must_say_how_it_is_read():
    single = random_forest(observation_spec=_env().observation_spec,
                           action_spec=_env().full_action_spec, seed=2)
    x = torch.randn(5, 3, 4)
    assert single(x).shape == (5, 3, 2) and single(x[0, 0]).shape == (2,)
    assert torch.equal(single(x)[1, 2], single(x[1, 2]))
    population = random_forest(_env(), 3, seed=2)
    with pytest.raises(ValueError, match="could be read two ways"):
        population(torch.randn(3, 4))  # [K, n]: 3 individuals x 1, or 3 shared observations?
    with pytest.raises(ValueError, match="pass shared=True"):
        population(torch.randn(5, 4))
    per_individual = population(x[:3, 0], shared=False)
    shared = population(x[:3, 0], shared=True)
    assert per_individual.shape == (3, 2) and shared.shape == (3, 3, 2)
    assert torch.equal(per_individual, torch.diagonal(shared, dim1=0, dim2=1).t())


# --- torch.compile ----------------------------------------------------------------------------
def test_torch_compile_fullgraph_equals_eager():
    pset = make_pset(4, "gpdqn")
    trees = [["add(mul(x2, 0.5), dif(x0, x3, -1.25))", "sin(mul(x1, 2.0))"],
             ["div(x0, sub(x1, 0.75))", "mul(x3, x3)"]]
    forest = Forest([[parse_tree(t, pset) for t in ind] for ind in trees], pset)
    compiled = torch.compile(forest, fullgraph=True)
    obs = torch.randn(2, 6, 4, generator=torch.Generator().manual_seed(0))
    weights = torch.randn(2, 6, 2, generator=torch.Generator().manual_seed(1))
    grads = []
    for module in (compiled, forest):
        x = obs.clone().requires_grad_()
        forest.constants.grad = None
        out = module(x)
        (out * weights).sum().backward()
        grads.append((out.detach(), forest.constants.grad.clone(), x.grad.clone()))
    for got, expected in zip(grads[0], grads[1], strict=True):
        assert torch.equal(got, expected)


def test_one_compiled_graph_serves_every_forest_of_one_layout():
    """16 Forests of one layout (K = 2, A = 2, 4 inputs): other constants, other trees, deep
    copies (a target network) go through one compiled function without a recompile (the
    custom op reads the Forest by a handle tensor, a graph input), outputs and gradients
    eager's bit for bit."""
    import copy

    from torch._dynamo.utils import counters

    pset = make_pset(4, "gpdqn")
    shapes = ["add(mul(x2, {c}), x3)", "sub(x0, mul(x1, {c}))", "dif(x2, mul(x0, {c}), x1)",
              "sin(add(x3, {c}))"]
    forests = []
    for i in range(8):
        trees = [[parse_tree(shapes[(i + j + a) % 4].format(c=0.25 * (i + 1) + j), pset)
                  for a in range(2)] for j in range(2)]
        forests.append(Forest(trees, pset))
    forests += [copy.deepcopy(forest) for forest in forests]
    with torch.no_grad():
        for i, forest in enumerate(forests[8:]):
            forest.constants.mul_(-0.5 - i)  # the copies' constants differ from the originals'

    def outputs(forest, x):
        return forest(x)

    compiled = torch.compile(outputs, fullgraph=True)
    torch._dynamo.reset()
    counters.clear()
    obs = torch.randn(2, 6, 4, generator=torch.Generator().manual_seed(0))
    weights = torch.randn(2, 6, 2, generator=torch.Generator().manual_seed(1))
    with torch._dynamo.config.patch(error_on_recompile=True):
        for forest in forests:
            results = []
            for function in (compiled, outputs):
                forest.constants.grad = None
                out = function(forest, obs)
                (out * weights).sum().backward()
                results.append((out.detach(), forest.constants.grad.clone()))
            for got, expected in zip(*results, strict=True):
                assert torch.equal(got, expected)
    assert counters["stats"]["unique_graphs"] == 1
    assert len({id(f._op_handle) for f in forests}) == 16  # each Forest its own handle


# --- self-describing state --------------------------------------------------------------------
def test_state_dict_is_self_describing(tmp_path):
    pset = make_pset(4, "gpdqn")
    forest = Forest([[parse_tree("add(mul(x2, 0.5), x3)", pset),
                      parse_tree("sub(x0, mul(x1, -2.0))", pset)]], pset, single=True)
    with torch.no_grad():
        forest.constants.add_(0.125)  # trained constants, not yet written back
    path = tmp_path / "forest.pt"
    torch.save(forest.state_dict(), path)
    state = torch.load(path, weights_only=True)
    rebuilt = Forest.from_state_dict(state)
    obs = torch.randn(7, 4)
    assert rebuilt.single and torch.equal(rebuilt(obs), forest(obs))
    assert rebuilt.tree_strings() == [["add(mul(x2, c), x3)", "sub(x0, mul(x1, c))"]]
    assert torch.equal(rebuilt.constants, forest.constants)
    # loading into other trees (same number of constants) is refused and changes nothing
    other = Forest([[parse_tree("add(mul(x3, 0.5), x2)", pset),
                     parse_tree("sub(x0, mul(x1, -2.0))", pset)]], pset, single=True)
    before = other.constants.detach().clone()
    with pytest.raises(ValueError, match="other trees"):
        other.load_state_dict(state)
    assert torch.equal(other.constants, before)
    # the same trees take it (a resumed run, a target network)
    same = Forest([[parse_tree("add(mul(x2, 9.0), x3)", pset),
                    parse_tree("sub(x0, mul(x1, 9.0))", pset)]], pset, single=True)
    same.load_state_dict(state)
    assert torch.equal(same(obs), forest(obs))


# --- PPO: the logits module under ClipPPOLoss -------------------------------------------------
def test_logits_module_trains_under_clip_ppo_loss():
    torch.manual_seed(0)
    env = _env(seed=5)
    pset = make_pset(4, "gpdqn")
    forest = Forest([[parse_tree("mul(x2, 0.1)", pset), parse_tree("mul(x3, 0.1)", pset)]], pset,
                    single=True)
    actor = make_probabilistic_actor(forest, env=env)  # OneHotCategorical for GymEnv's one-hot
    critic = ValueOperator(MLP(in_features=4, out_features=1, num_cells=[16]),
                           in_keys=["observation"])
    advantage = GAE(gamma=0.99, lmbda=0.95, value_network=critic)
    loss_module = ClipPPOLoss(actor, critic, entropy_coeff=0.0)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=5e-3)
    collector = Collector(env, actor, frames_per_batch=128, total_frames=256)
    for data in collector:
        with torch.no_grad():
            advantage(data)
        losses = []
        for _ in range(8):  # epochs on the batch
            parts = loss_module(data)
            loss = parts["loss_objective"] + parts["loss_critic"]
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        assert all(torch.isfinite(torch.tensor(losses))), losses
        assert losses[-1] < losses[0], losses
    collector.shutdown()
    assert forest.constants.grad is not None and forest.constants.grad.abs().sum() > 0


# --- linear_forest: the drop-in that learns ---------------------------------------------------
def _monomials(x: torch.Tensor, degree: int) -> torch.Tensor:
    """``[B, n]`` -> the features in the trees' constant order: ``x_i`` (degree 1), then
    ``x_i``, ``x_i * x_j`` (``i <= j``) for degree 2, then the bias's 1."""
    n = x.shape[-1]
    features = [x[:, i] for i in range(n)]
    if degree == 2:
        features += [x[:, i] * x[:, j] for i in range(n) for j in range(i, n)]
    return torch.stack([*features, torch.ones(len(x), dtype=x.dtype)], dim=1)


@pytest.mark.parametrize("degree", [1, 2])
def test_linear_forest_is_linear_in_its_constants_over_every_input(degree):
    import random

    env = _env()
    state = random.getstate()
    forest = linear_forest(env, degree=degree, seed=3)
    assert random.getstate() == state  # the global random state is left as it was
    n_features = 5 if degree == 1 else 15
    assert forest.single and forest.n_constants == [2 * n_features]
    weights = forest.constants.detach().double().view(2, n_features)  # one row per action
    assert weights.abs().max() <= 0.5 and weights.std() > 0.1  # nn.Linear's bound 1/sqrt(4)
    obs = torch.randn(64, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    expected = _monomials(obs, degree) @ weights.t()
    assert torch.allclose(forest(obs.float()).double(), expected, atol=1e-5)
    assert torch.equal(linear_forest(env, degree=degree, seed=3).constants, forest.constants)
    assert not torch.equal(linear_forest(env, degree=degree, seed=4).constants,
                           forest.constants)
    population = linear_forest(env, 3, degree=degree, seed=3)
    assert population.constants.shape == (3, 2 * n_features) and not population.single
    assert len({tuple(row.tolist()) for row in population.constants}) == 3
    with pytest.raises(ValueError, match="degree must be 1 or 2"):
        linear_forest(env, degree=3)


def test_a_linear_forest_trains_and_write_back_puts_the_trained_constants_in_its_formulas():
    import sympy

    from gp_torchrl import formula_strings

    env = _env()
    forest = linear_forest(env, seed=0)
    before = formula_strings(forest.individuals[0])
    obs = torch.randn(32, 4, generator=torch.Generator().manual_seed(0))
    optimizer = torch.optim.Adam(forest.parameters(), lr=0.1)
    for _ in range(5):  # any loss: push both outputs towards x2
        loss = (forest(obs) - obs[:, 2:3]).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert formula_strings(forest.individuals[0]) == before  # trees still hold the old ones
    forest.write_back()
    after = formula_strings(forest.individuals[0])
    assert after != before
    symbols = sympy.symbols("x0:4")
    for a, formula in enumerate(after):  # the printed formula computes the trained outputs
        function = sympy.lambdify(symbols, sympy.sympify(formula))
        values = torch.tensor([float(function(*row.tolist())) for row in obs])
        assert torch.allclose(values, forest(obs)[:, a].detach(), atol=2e-3)


# --- the example scripts, short ---------------------------------------------------------------
def _script_main(name: str):
    return runpy.run_path(str(ROOT / "scripts" / name), run_name="example")["main"]


def test_example_ppo_script_runs_short_and_trains_the_trees():
    result = _script_main("example_ppo.py")(
        ["--frames", "512", "--frames-per-batch", "256", "--num-envs", "2", "--mini-batch",
         "128", "--epochs", "2", "--test-every", "512", "--test-episodes", "1"])
    assert [frames for frames, _ in result["tests"]] == [512]
    assert result["tests"][0][1] >= 8  # a CartPole episode lasts at least 8 steps
    initial = linear_forest(_env(), seed=0)
    forest = result["forest"]
    assert not torch.equal(forest.constants, initial.constants)  # PPO moved the constants
    assert result["formulas"] == formula_strings_of(forest)  # written back
    assert result["formulas"] != formula_strings_of(initial)


def test_best_test_keeps_the_constants_of_the_best_score_only():
    forest = linear_forest(_env(), seed=0)
    best = BestTest(forest)
    assert not best.restore()  # nothing offered yet: nothing to restore
    first = forest.constants.detach().clone()
    assert best.offer(10.0)
    with torch.no_grad():
        forest.constants.add_(1.0)
    second = forest.constants.detach().clone()
    assert not best.offer(10.0) and not best.offer(3.0)  # not better: the first stays
    assert best.restore() and torch.equal(forest.constants, first) and best.score == 10.0
    with torch.no_grad():
        forest.constants.copy_(second)
    assert best.offer(11.0)
    with torch.no_grad():
        forest.constants.zero_()
    assert best.restore() and torch.equal(forest.constants, second)


def test_example_ppo_keep_best_restores_the_best_test_and_scores_fresh_episodes():
    args = ["--frames", "768", "--frames-per-batch", "256", "--num-envs", "2", "--mini-batch",
            "128", "--epochs", "2", "--test-every", "256", "--test-episodes", "1"]
    plain = _script_main("example_ppo.py")(args)
    assert plain["final"] is None
    kept = _script_main("example_ppo.py")(
        [*args, "--keep-best", "--final-episodes", "2", "--final-sampled"])
    assert kept["tests"] == plain["tests"]  # the same training: keeping changes nothing before
    assert kept["best"].score == max(score for _, score in kept["tests"])
    kept_constants = kept["forest"].constants.detach()
    assert torch.equal(kept_constants, kept["best"].state["constants"])  # restored at the end
    assert kept["final"] >= 8 and kept["sampled"] >= 8  # CartPole episodes last 8 steps at least
    assert plain["sampled"] is None


def test_example_ppo_temperature_sharpens_the_samples_and_leaves_the_greedy_action():
    script = runpy.run_path(str(ROOT / "scripts" / "example_ppo.py"), run_name="example")
    env = _env()
    forest = linear_forest(env, seed=0)
    temperature = script["Temperature"]()
    actor = script["make_actor"](forest, env, temperature)
    plain = script["make_actor"](forest, env, None)
    obs = torch.randn(64, 4)

    def actions(policy, mode):
        with set_exploration_type(mode), torch.no_grad():
            return policy(TensorDict({"observation": obs}, [64]))["action"].argmax(-1)

    temperature.value = 0.3
    greedy = actions(plain, ExplorationType.DETERMINISTIC)
    assert torch.equal(actions(actor, ExplorationType.DETERMINISTIC), greedy)
    temperature.value = 1e-6  # nearly zero: every sample is the greedy action
    assert torch.equal(actions(actor, ExplorationType.RANDOM), greedy)
    temperature.value = 1.0  # the plain actor's distribution
    torch.manual_seed(3)
    hot = actions(actor, ExplorationType.RANDOM)
    torch.manual_seed(3)
    assert torch.equal(hot, actions(plain, ExplorationType.RANDOM))
    result = script["main"](
        ["--frames", "512", "--frames-per-batch", "256", "--num-envs", "2", "--mini-batch",
         "128", "--epochs", "1", "--test-every", "512", "--test-episodes", "1",
         "--temperature-end", "0.25"])
    assert result["temperature"].value == pytest.approx(0.25)  # annealed to its end
    at = script["temperature_at"]
    assert at(0.0, 0.1) == 1.0 and at(1.0, 0.1) == pytest.approx(0.1)
    assert at(0.5, 0.01) == pytest.approx(0.1)  # geometric: half-way down in log
    assert at(0.3, 0.1, start=0.5) == 1.0 and at(0.5, 0.1, start=0.5) == 1.0
    assert at(0.75, 0.01, start=0.5) == pytest.approx(0.1)
    assert at(1.0, 0.1, start=0.5) == pytest.approx(0.1)
    for bad in ("0", "1.5", "-1"):
        with pytest.raises(SystemExit, match="--temperature-end must be in"):
            script["main"](["--temperature-end", bad])
    for bad in ("1", "-0.1"):
        with pytest.raises(SystemExit, match="--temperature-from must be in"):
            script["main"](["--temperature-end", "0.5", "--temperature-from", bad])


@pytest.mark.parametrize("options", [[], ["--anneal-lr", "--double-dqn"]])
def test_example_dqn_cartpole_script_runs_short_and_trains_the_trees(options):
    result = _script_main("example_dqn_cartpole.py")(
        ["--frames", "600", "--frames-per-batch", "100", "--init-random-frames", "200",
         "--updates", "2", "--batch-size", "32", "--test-every", "600", "--test-episodes", "1",
         *options])
    assert [frames for frames, _ in result["tests"]] == [600]
    initial = linear_forest(_env(), degree=2, seed=0)
    network = result["network"]
    assert not torch.equal(network.constants, initial.constants)  # DQN moved the constants
    assert result["formulas"] == formula_strings_of(network)
    assert result["formulas"] != formula_strings_of(initial)


def formula_strings_of(forest) -> list[str]:
    from gp_torchrl import formula_strings

    return formula_strings(forest.individuals[0])


# --- the README's section ---------------------------------------------------------------------
def section_snippets(path: Path, heading: str) -> list[str]:
    text = path.read_text()
    section = text.split(f"## {heading}", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def readme_snippets() -> list[str]:
    """The README's "Use it in your TorchRL code" and docs/torchrl.md's training and
    population sections."""
    return [*section_snippets(ROOT / "README.md", "Use it in your TorchRL code"),
            *section_snippets(ROOT / "docs" / "torchrl.md", "Training, then reading the formula"),
            *section_snippets(ROOT / "docs" / "torchrl.md", "A population on batched envs")]


def test_readme_torchrl_snippets_run(tmp_path):
    snippets = readme_snippets()
    assert len(snippets) >= 3
    for i, code in enumerate(snippets):
        script = tmp_path / f"snippet{i}.py"
        script.write_text(code)
        runpy.run_path(str(script), run_name="__main__")
