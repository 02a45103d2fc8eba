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
    TreeAlgoSettings,
    TreeLoop,
)
from gp_torchrl.algorithms.constant_search import constant_search_settings
from gp_torchrl.algorithms.dqn_training import (
    DQNSettings,
    ReplaySettings,
    TargetSettings,
    dqn_settings,
    train_population,
)
from gp_torchrl.run.config import ConfigError, group, key

__all__ = ["GPDQN", "GPDQNConfig"]


# --- settings -------------------------------------------------------------------------------------
@dataclass
class GPDQNConfig(TreeAlgoSettings):
    """``algo`` of GP-DQN (conf/algo/gpdqn.yaml)."""

    top_groups: ClassVar[dict] = {"buffer": ReplaySettings, "target": TargetSettings}
    name: str = key("gpdqn", "the algorithm (conf/algo/<name>.yaml)", "str")
    primitives: Any = key("gpdqn", "a primitive set's name or a list of primitives", "names")
    train_episodes: int = key(10, "M: DQN episodes per new individual", "int", low=1)
    eval_episodes: int = key(5, "E: greedy episodes that measure fitness", "int", low=1)
    lanes_per_individual: int = key(4, "N: env lanes each individual runs in parallel", "int",
                                    low=1)
    lane_pool: int | None = key(None, "L: lanes shared by all individuals in training (CPU); "
                                "null: N bound to each", "int", low=1, null=True)
    train_survivors: bool = key(False, "also keep training the survivors each generation",
                                "bool")
    reassess_episodes: int | None = key(None, "more greedy episodes per survivor each "
                                        "generation", "int", low=0, null=True)
    lamarckian: bool = key(True, "write trained constants back into the trees", "bool")
    constant_relative: bool = key(True, "constant mutation c + N(0, sigma |c|), else "
                                  "c + N(0, sigma)", "bool")
    dqn: DQNSettings = group(DQNSettings, "the DQN hyperparameters")

    def check(self) -> None:
        super().check()
        if self.reassess_episodes and self.train_survivors:
            raise ConfigError("algo.reassess_episodes needs train_survivors=false (trained "
                              "survivors are assessed afresh every generation)")


class GPDQN(TreeLoop):
    """Algorithm 3: mu + lambda Q-individuals, each new one trained for ``train_episodes`` DQN
    episodes then assessed greedily for ``eval_episodes``; NSGA-II on (mean return, complexity)."""

    name = "gpdqn"
    schema = GPDQNConfig

    def __init__(self, cfg: DictConfig, ctx: RunContext):
        super().__init__(cfg, ctx)
        self.dqn, self.replay, self.target = dqn_settings(cfg)

    @classmethod
    def check_run(cls, values: dict) -> None:
        if values["algo"].lane_pool is not None and values["device"] != "cpu":
            raise ConfigError("algo.lane_pool runs on the CPU only (device=cpu)")

    def _train_and_assess(self, individuals: list) -> None:
        if not individuals:
            return
        algo, ctx = self.cfg.algo, self.ctx
        k, lanes = len(individuals), algo.lanes_per_individual
        pool = algo.get("lane_pool")  # L lanes shared by all, N at most per individual
        result = train_population(
            individuals, self.pset, ctx.lanes(1, pool) if pool else ctx.lanes(k, lanes),
            train_episodes=algo.train_episodes, dqn=self.dqn, replay=self.replay,
            target=self.target, device=ctx.device, lamarckian=algo.lamarckian,
            lanes_per_individual=lanes if pool else None,
        )
        ctx.count(result.episodes, result.frames, int(result.diverged.sum()))
        # greedy: the argmax of the Q-values (make_policy_actor, which the direct assessment
        # loop calls as bare tensor ops; the same actions as the Q-actor's QValueModule)
        self.assess_trained(individuals, result.trained, result.diverged.tolist())

    @classmethod
    def episodes_needed(cls, cfg: DictConfig, generation: int) -> int:
        algo, evo = cfg.algo, cfg.evolution
        per_individual = algo.train_episodes + algo.eval_episodes
        search = constant_search_settings(algo.get("constant_search"))
        if generation == 0:
            return evo.mu * per_individual + search.episodes_at_most(evo.mu)
        search_at_most = search.episodes_at_most(evo.mu + evo.lambda_)
        if algo.train_survivors:  # survivors are trained and assessed afresh
            return (evo.lambda_ + evo.mu) * per_individual + search_at_most
        return (evo.lambda_ * per_individual + evo.mu * (algo.get("reassess_episodes") or 0)
                + search_at_most)

