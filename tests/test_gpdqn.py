"""GP-DQN pieces: replay modes, target modes, bootstrapping, one generation, an end-to-end run."""

import json
import random
from pathlib import Path

import pytest
import torch
from conftest import ROOT, run_script, train
from tensordict import TensorDict
from torchrl.objectives import DQNLoss

from gp_torchrl import Forest, make_pset, make_q_actor, parse_tree
from gp_torchrl.algorithms.dqn_training import (
    DQNSettings,
    Replay,
    ReplaySettings,
    TargetSettings,
    _target_updater,
    train_population,
)
from gp_torchrl.rl.envs import make_lanes
from gp_torchrl.trees.evolution import Individual, init_population

K, N, N_INPUTS, A = 3, 2, 4, 2


def transitions_td(k: int, b: int, n_inputs: int, n_actions: int) -> TensorDict:
    """A zero ``[K, B]`` batch with the keys the replay stores."""
    return TensorDict(
        {
            "observation": torch.zeros(k, b, n_inputs),
            "action": torch.zeros(k, b, dtype=torch.long),
            "next": {
                "observation": torch.zeros(k, b, n_inputs),
                "reward": torch.zeros(k, b, 1),
                "done": torch.zeros(k, b, 1, dtype=torch.bool),
                "terminated": torch.zeros(k, b, 1, dtype=torch.bool),
            },
        },
        [k, b],
    )


def tagged_step(step: int) -> TensorDict:
    """One env step of [K, N] lanes whose observations carry (individual, lane, step) tags."""
    td = transitions_td(K, N, N_INPUTS, A)
    individual = torch.arange(K, dtype=torch.float32)[:, None].expand(K, N)
    lane = torch.arange(N, dtype=torch.float32)[None, :].expand(K, N)
    td["observation"][..., 0] = individual
    td["observation"][..., 1] = lane
    td["observation"][..., 2] = float(step)
    return td


def fill(replay: Replay, steps: int, counted=None) -> None:
    for s in range(steps):
        mask = torch.ones(K, N, dtype=torch.bool) if counted is None else counted(s)
        replay.add(tagged_step(s), mask)


def test_individual_buffers_never_mix_individuals():
    torch.manual_seed(0)
    replay = Replay(ReplaySettings("individual", capacity=100, warmup=4), K, N, batch_size=8)
    fill(replay, 30)
    assert replay.ready()
    for _ in range(5):
        batch = replay.sample()
        assert batch.batch_size == (K, 8)
        owner = batch["observation"][..., 0]
        assert torch.equal(owner, torch.arange(K, dtype=torch.float32)[:, None].expand_as(owner))
        assert batch["weight"].eq(1).all()
        assert len(set(batch["observation"][..., 2].flatten().tolist())) > 1  # different steps


def test_individual_buffers_weigh_out_frozen_lanes():
    torch.manual_seed(0)
    replay = Replay(ReplaySettings("individual", capacity=100, warmup=1), K, N, batch_size=8)

    def counted(step):  # lane 1 of individual 0 stops counting after step 4
        mask = torch.ones(K, N, dtype=torch.bool)
        mask[0, 1] = step < 5
        return mask

    fill(replay, 20, counted)
    batch = replay.sample()
    frozen = (batch["observation"][0, :, 1] == 1) & (batch["observation"][0, :, 2] >= 5)
    assert torch.equal(batch["weight"][0], (~frozen).float())
    assert batch["weight"][1:].eq(1).all()


def test_shared_buffer_mixes_individuals_and_keeps_only_counted_transitions():
    torch.manual_seed(0)
    replay = Replay(ReplaySettings("shared", capacity=1000, warmup=10), K, N, batch_size=64)

    def counted(step):  # individual 2 never counts
        mask = torch.ones(K, N, dtype=torch.bool)
        mask[2] = False
        return mask

    fill(replay, 30, counted)
    assert len(replay.buffer) == 30 * (K - 1) * N
    batch = replay.sample()
    assert batch.batch_size == (K, 64)
    for k in range(K):  # every individual draws from everybody's (counted) experience
        owners = set(batch["observation"][k, :, 0].tolist())
        assert owners == {0.0, 1.0}


def test_no_buffer_trains_on_the_step_just_collected():
    replay = Replay(ReplaySettings("none"), K, N, batch_size=8)
    assert not replay.ready()
    fill(replay, 3)
    batch = replay.sample()
    assert batch.batch_size == (K, N)
    assert batch["observation"][..., 2].eq(2).all()


def small_loss(seed=0):
    random.seed(seed)
    pset = make_pset(N_INPUTS)
    population = [[parse_tree("add(mul(x0, 0.5), 0.25)", pset), parse_tree("sub(x1, 0.75)", pset)]
                  for _ in range(K)]
    forest = Forest(population, pset)
    loss = DQNLoss(make_q_actor(forest, action_space="categorical"), delay_value=True,
                   loss_function="l2", reduction="none", action_space="categorical")
    loss.make_value_estimator(gamma=0.9)
    return forest, loss


def target_constants(loss):
    return loss.target_value_network_params["module", "0", "module", "forest", "constants"]


def test_soft_target_moves_by_tau_every_update():
    forest, loss = small_loss()
    updater = _target_updater(loss, TargetSettings("soft", tau=0.25))
    for _ in range(3):
        before = target_constants(loss).detach().clone()
        with torch.no_grad():
            forest.constants.add_(1.0)
        updater.step()
        torch.testing.assert_close(
            target_constants(loss), 0.75 * before + 0.25 * forest.constants.detach()
        )


def test_hard_target_copies_every_interval_updates():
    forest, loss = small_loss()
    updater = _target_updater(loss, TargetSettings("hard", interval=4))
    initial = target_constants(loss).detach().clone()
    copies = []
    for update in range(1, 13):
        with torch.no_grad():
            forest.constants.add_(1.0)
        updater.step()
        if torch.equal(target_constants(loss), forest.constants.detach()):
            copies.append(update)
        elif not copies:
            assert torch.equal(target_constants(loss), initial)
    assert copies == [4, 8, 12]


def test_td_target_bootstraps_on_truncation_not_on_termination():
    forest, loss = small_loss()
    td = transitions_td(K, 1, N_INPUTS, A)
    td["next", "observation"][..., 1] = 2.0  # next Q = max(0.25, 2 - 0.75) = 1.25
    td["next", "reward"][:] = 1.0
    td["next", "done"][:] = True
    td["next", "terminated"][0] = True  # individual 0 terminates; 1 and 2 are truncated
    td["action"][:] = 0
    loss(td)
    target = loss.value_estimator.value_estimate(td.clone())  # r + gamma * (1 - term) * max Q'
    expected = torch.tensor([1.0, 1.0 + 0.9 * 1.25, 1.0 + 0.9 * 1.25])
    torch.testing.assert_close(target[:, 0, 0], expected)


@pytest.mark.parametrize("mode", ["none", "individual", "shared"])
def test_one_generation_trains_exactly_its_episodes(mode):
    random.seed(0)
    torch.manual_seed(0)
    env = make_lanes("CartPole-v1", 4, 2, seed=0, max_episode_steps=50)
    pset = make_pset(4)
    population = [Individual(t) for t in init_population(pset, 4, 2, min_depth=1, max_depth=3)]
    before = [str(tree) for ind in population for tree in ind]
    result = train_population(
        population, pset, env, train_episodes=3, dqn=DQNSettings(batch_size=16),
        replay=ReplaySettings(mode, capacity=1000, warmup=16), target=TargetSettings("soft"),
    )
    env.close()
    assert result.episodes == 4 * 3
    assert result.returns.shape == (4, 3)
    assert not result.returns.isnan().any()
    # training episode returns of CartPole are their lengths; frames are their sum
    assert result.frames == int(result.returns.sum())
    assert result.updates > 0
    after = [str(tree) for ind in population for tree in ind]
    assert after != before  # Lamarckian write-back of the trained constants


def train_tiny(tmp_path: Path, *overrides: str) -> Path:
    """``scripts/train.py`` on CartPole with mu = lambda = 4, M = E = 2 on 2 lanes of 60 steps;
    returns the run folder (the run must succeed)."""
    run_dir = tmp_path / "run"
    train(run_dir, ["evolution.mu=4", "evolution.lambda_=4", "algo.train_episodes=2",
                    "algo.eval_episodes=2", "algo.lanes_per_individual=2",
                    "env.max_episode_steps=60", "progress=false", *overrides], timeout=120)
    return run_dir


@pytest.mark.slow
def test_train_script_end_to_end_writes_every_output(tmp_path):
    run_dir = train_tiny(tmp_path, "evolution.generations=2", "final_eval_episodes=5")
    for name in ("stats.csv", "pareto.json", "best.json", "checkpoint.json", ".hydra/config.yaml"):
        assert (run_dir / name).stat().st_size > 0, name
    rows = (run_dir / "stats.csv").read_text().splitlines()
    assert rows[0].startswith("generation,episodes,frames,best_return,mean_return,best_complexity")
    assert len(rows) == 1 + 3
    # episodes: mu * (M + E) at generation 0, then lambda * (M + E) per generation
    assert [int(r.split(",")[1]) for r in rows[1:]] == [16, 32, 48]
    best = json.loads((run_dir / "best.json").read_text())
    assert best["env"] == "CartPole-v1" and best["algo"] == "gpdqn"
    assert best["episodes"] == 5 and len(best["trees"]) == 2
    pareto = json.loads((run_dir / "pareto.json").read_text())
    assert isinstance(pareto, list) and pareto
    logged = (run_dir / "logs" / "scalars" / "train" / "best_return.csv").read_text()
    assert len(logged.strip().splitlines()) == 3  # torchrl CSVLogger: one row per generation


@pytest.mark.slow
def test_train_script_with_a_lane_pool_counts_the_same_episodes(tmp_path):
    run_dir = train_tiny(tmp_path, "evolution.generations=1", "final_eval_episodes=2",
                         "algo.lane_pool=3")  # 3 lanes for 4 individuals, 2 at most each
    rows = (run_dir / "stats.csv").read_text().splitlines()
    assert [int(r.split(",")[1]) for r in rows[1:]] == [16, 32]
    assert json.loads((run_dir / "best.json").read_text())["episodes"] == 2
    bad = train(tmp_path / "bad", ["algo.lane_pool=0"], ok=False, timeout=60)
    assert bad.returncode == 2 and "algo.lane_pool must be an integer >= 1" in bad.stderr
    assert not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_survivors_reassessed_each_generation_accumulate_their_returns(tmp_path):
    run_dir = train_tiny(tmp_path, "evolution.generations=3", "algo.reassess_episodes=3",
                         "final_eval_episodes=2")
    rows = (run_dir / "stats.csv").read_text().splitlines()[1:]
    # mu * (M + E) at generation 0, then lambda * (M + E) + mu * 3 re-assessment episodes
    assert [int(r.split(",")[1]) for r in rows] == [16, 44, 72, 100]
    population = json.loads((run_dir / "checkpoint.json").read_text())["population"]
    lengths = sorted(len(ind["returns"]) for ind in population)
    # an individual has its E episodes plus 3 per generation it survived into
    assert all((n - 2) % 3 == 0 for n in lengths), lengths
    assert lengths[-1] > 2  # someone survived a generation and was re-assessed
    for ind in population:
        assert ind["fitness"][0] == pytest.approx(sum(ind["returns"]) / len(ind["returns"]))


def test_with_reassessment_best_json_recommends_among_the_reassessed():
    from hydra import compose, initialize_config_dir

    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.algorithms.gpdqn import GPDQN

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["algo.eval_episodes=2", "algo.reassess_episodes=3"])
    algorithm = GPDQN(cfg, RunContext(cfg, N_INPUTS, A))
    pset = algorithm.pset

    def individual(returns, tree="x0"):
        ind = Individual([parse_tree(tree, pset), parse_tree("x1", pset)])
        ind.returns = returns
        ind.fitness.values = (sum(returns) / len(returns), float(ind.complexity))
        return ind

    lucky_newcomer = individual([500.0, 500.0])  # its E = 2 episodes only
    measured = individual([400.0] * 5)  # E + one re-assessment of 3
    measured_complex = individual([400.0] * 8, tree="add(x0, x2)")
    assert algorithm.recommend([lucky_newcomer, measured_complex, measured]) is measured
    assert algorithm.recommend([lucky_newcomer]) is lucky_newcomer  # nobody re-assessed yet
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        plain = GPDQN(compose("config"), RunContext(cfg, N_INPUTS, A))
    assert plain.recommend([measured, lucky_newcomer]) is lucky_newcomer


def test_reassessment_and_training_survivors_exclude_each_other():
    from hydra import compose, initialize_config_dir

    from gp_torchrl.run.experiment import ConfigError, validate

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["algo.reassess_episodes=2",
                                           "algo.train_survivors=true"])
        negative = compose("config", overrides=["algo.reassess_episodes=-1"])
    with pytest.raises(ConfigError, match="reassess_episodes needs train_survivors=false"):
        validate(cfg)
    with pytest.raises(ConfigError, match="reassess_episodes must be an integer >= 0"):
        validate(negative)


@pytest.mark.slow
def test_bad_config_fails_fast_with_one_line_and_no_run_folder(tmp_path):
    run_dir = tmp_path / "run"
    done = train(run_dir, ["evolution.mu=0"], ok=False, timeout=60)
    assert done.returncode == 2
    assert "evolution.mu must be an integer >= 1" in done.stderr
    assert "Traceback" not in done.stderr
    assert not run_dir.exists()


def test_a_config_key_the_code_does_not_read_is_an_error():
    from hydra import compose, initialize_config_dir

    from gp_torchrl.run.experiment import ConfigError, validate

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        validate(compose("config"))
        cfg = compose("config", overrides=["+algo.dqn.eps_decay_frames=5"])
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['eps_decay_frames'\] in algo.dqn"):
        validate(cfg)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["+algo.lamarkian=false"])
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['lamarkian'\] in algo"):
        validate(cfg)


def test_without_lamarckian_write_back_the_genotypes_keep_their_constants():
    random.seed(0)
    torch.manual_seed(0)
    env = make_lanes("CartPole-v1", 3, 2, seed=0, max_episode_steps=50)
    pset = make_pset(4)
    population = [Individual(t) for t in init_population(pset, 3, 2, min_depth=2, max_depth=3)]
    before = [[str(tree) for tree in ind] for ind in population]
    result = train_population(
        population, pset, env, train_episodes=3, dqn=DQNSettings(), replay=ReplaySettings(),
        target=TargetSettings(), lamarckian=False,
    )
    env.close()
    assert [[str(tree) for tree in ind] for ind in population] == before
    trained = [[str(tree) for tree in ind] for ind in result.trained]
    assert trained != before  # the assessed phenotypes carry the trained constants


@pytest.mark.slow
def test_plain_torchrl_example_runs_and_trains_constants():
    done = run_script(ROOT / "scripts" / "example_dqn.py", ["--serial", "--iterations", "6"],
                      timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    iterations = [line for line in lines if line.startswith("iteration")]
    assert len(iterations) == 6
    losses = [float(v) for v in iterations[-1].split("loss")[1].split()]
    assert len(losses) == 4 and torch.isfinite(torch.tensor(losses)).all()
    returns = iterations[-1].split("return")[1].split("loss")[0].split()
    assert len(returns) == 4 and any(r != "nan" for r in returns)  # an episode ended
    formulas = [line for line in lines if line.startswith("individual")]
    assert len(formulas) == 4
    assert "x2 + 0.1*x3" not in formulas[0]  # the constants moved


# --- train_freq: several env steps per collector batch -------------------------------------------
def tagged_batch(first_step: int, steps: int) -> TensorDict:
    """``steps`` env steps ``[K, N, T]`` (time last, as a collector batch) of tagged lanes."""
    return torch.stack([tagged_step(first_step + t) for t in range(steps)], dim=-1)


def test_no_buffer_with_several_steps_per_batch_trains_on_those_steps():
    replay = Replay(ReplaySettings("none"), K, N, batch_size=8)
    counted = torch.ones(K, N, 3, dtype=torch.bool)
    counted[1, 0, 2] = False
    replay.add(tagged_batch(0, 3), torch.ones(K, N, 3, dtype=torch.bool))
    replay.add(tagged_batch(3, 3), counted)
    batch = replay.sample()
    assert batch.batch_size == (K, N * 3)
    owner = batch["observation"][..., 0]
    assert torch.equal(owner, torch.arange(K, dtype=torch.float32)[:, None].expand_as(owner))
    assert sorted(set(batch["observation"][..., 2].flatten().tolist())) == [3.0, 4.0, 5.0]
    # each (lane, step) once, weighted by whether it counted
    for k in range(K):
        pairs = {(lane, step) for lane, step in batch["observation"][k, :, 1:3].tolist()}
        assert pairs == {(lane, step) for lane in range(N) for step in (3.0, 4.0, 5.0)}
    late = (batch["observation"][1, :, 1] == 0) & (batch["observation"][1, :, 2] == 5)
    assert torch.equal(batch["weight"][1], (~late).float())
    assert batch["weight"][[0, 2]].eq(1).all()


@pytest.mark.parametrize("mode", ["individual", "shared"])
def test_buffers_store_multi_step_batches_step_by_step(mode):
    torch.manual_seed(0)
    capacity = N * 5 if mode == "individual" else K * N * 5  # 5 steps of all lanes
    replay = Replay(ReplaySettings(mode, capacity=capacity, warmup=1), K, N, batch_size=8)
    for first in (0, 4):  # 8 steps into a buffer of 5 steps: the 3 oldest are overwritten
        replay.add(tagged_batch(first, 4), torch.ones(K, N, 4, dtype=torch.bool))
    stored = replay.buffer[:]["observation"]
    assert sorted(set(stored[..., 2].flatten().tolist())) == [3.0, 4.0, 5.0, 6.0, 7.0]
    batch = replay.sample()
    assert batch.batch_size == (K, 8)
    if mode == "individual":  # individuals never mix
        owner = batch["observation"][..., 0]
        assert torch.equal(owner, torch.arange(K, dtype=torch.float32)[:, None].expand_as(owner))


def cartpole_generation(mode: str, train_freq: int, episodes: int = 3, updates_per_step: int = 1,
                        *, env_id: str = "CartPole-v1", target: str = "soft",
                        direct: bool = True):
    random.seed(0)
    torch.manual_seed(0)
    env = make_lanes(env_id, 4, 2, seed=0, max_episode_steps=50)
    n_inputs, n_actions = int(env.observation_spec["observation"].shape[-1]), int(
        env.full_action_spec["action"].space.n)
    pset = make_pset(n_inputs)
    population = [Individual(t) for t in
                  init_population(pset, 4, n_actions, min_depth=1, max_depth=3)]
    try:
        return train_population(
            population, pset, env, train_episodes=episodes,
            dqn=DQNSettings(batch_size=16, train_freq=train_freq,
                            updates_per_step=updates_per_step),
            replay=ReplaySettings(mode, capacity=1000, warmup=16),
            target=TargetSettings(target, interval=5), direct=direct,
        )
    finally:
        env.close()


@pytest.mark.parametrize("mode", ["none", "individual", "shared"])
@pytest.mark.parametrize(("train_freq", "target", "env_id"), [
    (1, "hard", "CartPole-v1"), (3, "soft", "CartPole-v1"),
    pytest.param(1, "soft", "LunarLander-v3", marks=pytest.mark.slow)])
def test_direct_steps_train_as_the_collector_does_bit_for_bit(mode, train_freq, target, env_id):
    """The direct loop (the default) and torchrl's Collector give the same episodes, updates,
    trained constants and torch random stream."""
    runs = []
    for direct in (False, True):
        result = cartpole_generation(mode, train_freq, episodes=4, env_id=env_id, target=target,
                                     direct=direct)
        runs.append((result, [str(tree) for ind in result.trained for tree in ind],
                     torch.rand(3)))
    (collected, trees_c, rng_c), (direct, trees_d, rng_d) = runs
    assert collected.updates > 0 and collected.episodes == 4 * 4
    assert (direct.frames, direct.episodes, direct.updates) == (
        collected.frames, collected.episodes, collected.updates)
    assert torch.equal(direct.returns, collected.returns)
    assert torch.equal(direct.diverged, collected.diverged)
    assert trees_d == trees_c  # the trained constants, written back
    assert torch.equal(rng_d, rng_c)


@pytest.mark.parametrize("mode", ["none", "individual", "shared"])
@pytest.mark.parametrize("train_freq", [3, 8])
def test_several_steps_per_batch_train_exactly_their_episodes(mode, train_freq, monkeypatch):
    from gp_torchrl.rl import envs

    simulated = []  # lanes the simulator stepped, per step
    original = envs._LaneSyncVectorEnv.step

    def spy(self, actions):
        mask = self.step_mask
        simulated.append(len(self.envs) if mask is None else int(mask.sum()))
        return original(self, actions)

    monkeypatch.setattr(envs._LaneSyncVectorEnv, "step", spy)
    result = cartpole_generation(mode, train_freq, episodes=3)
    assert result.episodes == 4 * 3
    assert not result.returns.isnan().any()
    # CartPole returns are episode lengths; the lanes are paused within a batch as soon as
    # their individual has its episodes: the simulator ran exactly the counted steps
    assert result.frames == int(result.returns.sum()) == sum(simulated)
    assert result.updates > 0


def test_no_buffer_with_train_freq_trains_on_every_counted_transition_once(monkeypatch):
    from gp_torchrl.algorithms import dqn_training as gpdqn

    sampled = []
    original = gpdqn.Replay.sample

    def spy(self):
        batch = original(self)
        sampled.append((tuple(batch.batch_size), float(batch["weight"].sum())))
        return batch

    monkeypatch.setattr(gpdqn.Replay, "sample", spy)
    result = cartpole_generation("none", train_freq=5)
    assert result.updates == len(sampled) > 1
    assert {shape for shape, _ in sampled} == {(4, 2 * 5)}  # [K, N * train_freq]
    assert sum(weight for _, weight in sampled) == result.frames  # each counted step once


def test_train_freq_must_be_a_positive_integer():
    with pytest.raises(ValueError, match="train_freq must be an integer >= 1"):
        cartpole_generation("none", train_freq=0)


def test_lane_pool_gives_free_lanes_to_the_individuals_with_the_most_episodes_to_start():
    import numpy as np

    from gp_torchrl.algorithms.dqn_training import _LanePool
    from gp_torchrl.rl.assessment import LaneAccounts

    accounts = LaneAccounts(3, 3, np.array([5, 2, 3]), idle=True)
    assert accounts.n_active == 0
    pool = _LanePool(accounts, 4)
    started = pool.assign(np.arange(4))
    # the r-th new lane of an individual counts r episodes fewer to start: 5 4 3 | 2 1 | 3 2 1;
    # the four highest are individual 0's three and individual 2's first (a tie goes low)
    assert started.tolist() == [0, 1, 2, 3]
    assert pool.lane_slot.tolist() == [0, 1, 2, 6]  # slots k * N + j
    assert accounts.active.tolist() == [[True] * 3, [False] * 3, [True, False, False]]
    assert accounts.started.tolist() == [3, 0, 1]
    assert accounts.slot[0].tolist() == [0, 1, 2] and accounts.slot[2, 0] == 0
    # individual 0 ends an episode in slot 1 and goes on there (it has two to start)
    reward, done = np.zeros((3, 3), np.float32), np.zeros((3, 3), bool)
    done[0, 1] = True
    restart = accounts.update(reward, done)
    assert restart.tolist() == [[False, True, False], [False] * 3, [False] * 3]
    assert accounts.slot[0, 1] == 3 and accounts.started[0] == 4
    # then slots 0 and 2 end together: slot 0 takes its last episode, slot 2's lane is free
    done[:] = False
    done[0, [0, 2]] = True
    restart = accounts.update(reward, done)
    assert restart.tolist() == [[True, False, False], [False] * 3, [False] * 3]
    freed = pool.slot_lane[[2]]
    assert freed.tolist() == [2]
    pool.release(freed)
    assert pool.assign(freed).tolist() == [2]
    # individuals 1 and 2 both have two to start: the tie goes to the lower index
    assert pool.lane_slot[2] == 1 * 3 + 0
    assert accounts.started.tolist() == [5, 1, 1] and accounts.slot[1, 0] == 0
    # nobody can take a lane any more once all have started their episodes
    accounts.started[:] = accounts.quota
    pool.release(np.array([3]))
    assert pool.assign(np.array([3])).tolist() == []


@pytest.mark.parametrize("mode", ["none", "individual", "shared"])
def test_lane_pool_trains_exactly_its_episodes_with_at_most_n_lanes_each(mode, monkeypatch):
    from gp_torchrl.algorithms import dqn_training as gpdqn
    from gp_torchrl.rl import envs

    simulated, most = [], []
    original_step, original_assign = envs._LaneSyncVectorEnv.step, gpdqn._LanePool.assign

    def spy_step(self, actions):
        mask = self.step_mask
        simulated.append(len(self.envs) if mask is None else int(mask.sum()))
        return original_step(self, actions)

    def spy_assign(self, free):
        lanes = original_assign(self, free)
        busy = (self.slot_lane >= 0).reshape(self.k, self.n).sum(1)
        most.append(int(busy.max()))
        return lanes

    monkeypatch.setattr(envs._LaneSyncVectorEnv, "step", spy_step)
    monkeypatch.setattr(gpdqn._LanePool, "assign", spy_assign)
    random.seed(0)
    torch.manual_seed(0)
    pset = make_pset(4)
    population = [Individual(t) for t in init_population(pset, 5, 2, min_depth=1, max_depth=3)]
    env = make_lanes("CartPole-v1", 1, 4, seed=0, max_episode_steps=40)  # 4 lanes for 5
    try:
        result = train_population(
            population, pset, env, train_episodes=3, dqn=DQNSettings(batch_size=16),
            replay=ReplaySettings(mode, capacity=1000, warmup=16), target=TargetSettings("soft"),
            lanes_per_individual=2,
        )
    finally:
        env.close()
    assert result.episodes == 5 * 3 and result.returns.shape == (5, 3)
    assert not result.returns.isnan().any()
    # CartPole returns are lengths: every simulated lane-step counted, and only those
    assert result.frames == int(result.returns.sum()) == sum(simulated)
    assert result.updates > 0
    assert max(most) <= 2
    with pytest.raises(ValueError, match="needs the direct loop"):
        cartpole_lanes = make_lanes("CartPole-v1", 1, 4, seed=0)
        try:
            train_population(population, pset, cartpole_lanes, train_episodes=1,
                             dqn=DQNSettings(), replay=ReplaySettings("none"),
                             target=TargetSettings("soft"), lanes_per_individual=2, direct=False)
        finally:
            cartpole_lanes.close()
