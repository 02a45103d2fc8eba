"""GP-DQN: Algorithm 3 of the thesis, batched over the population on TorchRL.

A (mu + lambda) population of Q-individuals (A trees each, one per action). Every new individual
is trained for ``train_episodes`` episodes with DQN (target trees, hard or soft updates, replay
buffer none / individual / shared), assessed greedily for ``eval_episodes`` episodes, and mu
survivors of mu + lambda are chosen by NSGA-II on (mean return, complexity).

All individuals of a generation train at once: one Forest holds them all, one env of ``[K, N]``
lanes steps them all (individual k owns lanes ``[k, :]``), and one ``DQNLoss`` call with
``reduction="none"`` gives the ``[K, B]`` losses, summed over individuals after a mean over each
individual's own samples, so every individual's gradient has its own scale.

The order of this file is the order of the algorithm: its settings, then the evolutionary loop
(:class:`GPDQN`, one generation at a time, driven by ``gp_torchrl.run.experiment.run``); one
generation's batched DQN training is ``gp_torchrl.algorithms.dqn_training``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from omegaconf import DictConfig

from gp_torchrl.algorithms.algorithm import (
    RunContext,
    TreeLoop,
    TreeLoopSettings,
)
from gp_torchrl.algorithms.constant_search import constant_search_settings
from gp_torchrl.algorithms.dqn_training import (
    DQNSettings,
    ReplaySettings,
    TargetSettings,
    dqn_settings,
    train_population,
)
from gp_torchrl.algorithms.injection import InjectionSettings, Injector, fittest, worst
from gp_torchrl.run.config import ConfigError, from_node, group, key

__all__ = ["GPDQN", "GPDQNConfig"]


# --- settings -------------------------------------------------------------------------------------
@dataclass
class GPDQNConfig(TreeLoopSettings):
    """``algo`` of GP-DQN (conf/algo/gpdqn.yaml)."""

    top_groups: ClassVar[dict] = {"buffer": ReplaySettings, "target": TargetSettings}
    name: str = key("gpdqn", "the algorithm (conf/algo/<name>.yaml)", "str")
    primitives: Any = key("gpdqn", "a primitive set's name or a list of primitives", "names")
    dqn: DQNSettings = group(DQNSettings, "the DQN hyperparameters")
    injection: InjectionSettings = group(InjectionSettings, "ERL's actor injection of a "
                                         "gradient-trained tree learner")


class GPDQN(TreeLoop):
    """Algorithm 3: mu + lambda Q-individuals, each new one trained for ``train_episodes`` DQN
    episodes then assessed greedily for ``eval_episodes``; NSGA-II on (mean return, complexity)."""

    name = "gpdqn"
    schema = GPDQNConfig

    def __init__(self, cfg: DictConfig, ctx: RunContext):
        super().__init__(cfg, ctx)
        self.dqn, self.replay, self.target = dqn_settings(cfg)
        injection = from_node(InjectionSettings, cfg.algo.get("injection") or {})
        self.injector = Injector(injection, self.pset, self.dqn, self.target, ctx.device) \
            if injection.every else None

    @classmethod
    def check_run(cls, values: dict) -> None:
        if values["algo"].lane_pool is not None and values["device"] != "cpu":
            raise ConfigError("algo.lane_pool runs on the CPU only (device=cpu)")

    def _train_and_assess(self, individuals: list) -> None:
        # greedy: the argmax of the Q-values (make_policy_actor, which the direct assessment
        # loop calls as bare tensor ops; the same actions as the Q-actor's QValueModule)
        algo, injector = self.cfg.algo, self.injector
        self.train_on_lanes(individuals, lambda env, pooled: train_population(
            individuals, self.pset, env, train_episodes=algo.train_episodes, dqn=self.dqn,
            replay=self.replay, target=self.target, device=self.ctx.device,
            lamarckian=algo.lamarckian, lanes_per_individual=pooled,
            observe=None if injector is None else injector.record))
        if injector is not None:  # the learner trains on all of the population's experience
            injector.train()

    # --- actor injection (algo.injection; off: every=0) ---
    def initial_population(self) -> list:
        population = super().initial_population()
        if self.injector is not None:  # the learner starts from the fittest
            self.injector.reset_to(fittest(population))
        return population

    def next_generation(self, population: list, generation: int) -> list:
        survivors = super().next_generation(population, generation)
        if self.injector is not None and self.injector.due(generation):
            self.inject(survivors)
        return survivors

    def inject(self, population: list) -> None:
        """A copy of the learner, assessed greedily as any new individual, in place of the
        worst of ``population`` (in place); the learner then restarts from the fittest."""
        new, diverged = self.injector.injected()
        self.assess_trained([new], [new], [diverged])
        population[worst(population)] = new
        self.injector.reset_to(fittest(population))

    def checkpoint_state(self, out_dir, generation: int) -> dict | None:
        return None if self.injector is None else self.injector.state(out_dir, generation)

    def restore_state(self, state: dict, out_dir) -> None:
        if self.injector is None:
            raise ValueError("a learner's state, but algo.injection.every is 0")
        self.injector.restore(state, out_dir)

    @classmethod
    def episodes_needed(cls, cfg: DictConfig, generation: int) -> int:
        algo, evo = cfg.algo, cfg.evolution
        per_individual = algo.train_episodes + algo.eval_episodes
        search = constant_search_settings(algo.get("constant_search"))
        if generation == 0:
            return evo.mu * per_individual + search.episodes_at_most(evo.mu)
        every = (algo.get("injection") or {}).get("every") or 0
        # (an injection: the greedy assessment of the learner's copy)
        search_at_most = search.episodes_at_most(evo.mu + evo.lambda_)
        search_at_most += algo.eval_episodes if every and generation % every == 0 else 0
        if algo.train_survivors:  # survivors are trained and assessed afresh
            return (evo.lambda_ + evo.mu) * per_individual + search_at_most
        return (evo.lambda_ * per_individual + evo.mu * (algo.get("reassess_episodes") or 0)
                + search_at_most)

