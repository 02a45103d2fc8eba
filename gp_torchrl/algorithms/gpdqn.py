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
from gp_torchrl.algorithms.injection import InjectionLoop, InjectionSettings
from gp_torchrl.run.config import ConfigError, group, key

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


class GPDQN(InjectionLoop, TreeLoop):
    """Algorithm 3: mu + lambda Q-individuals, each new one trained for ``train_episodes`` DQN
    episodes then assessed greedily for ``eval_episodes``; NSGA-II on (mean return, complexity)."""

    name = "gpdqn"
    schema = GPDQNConfig

    def __init__(self, cfg: DictConfig, ctx: RunContext):
        super().__init__(cfg, ctx)
        self.dqn, self.replay, self.target = dqn_settings(cfg)
        self.setup_injection(cfg, self.dqn, self.target)

    @classmethod
    def check_run(cls, values: dict) -> None:
        if values["algo"].lane_pool is not None and values["device"] != "cpu":
            raise ConfigError("algo.lane_pool runs on the CPU only (device=cpu)")

    def _train_and_assess(self, individuals: list) -> None:
        # greedy: the argmax of the Q-values (make_policy_actor, which the direct assessment
        # loop calls as bare tensor ops; the same actions as the Q-actor's QValueModule)
        algo = self.cfg.algo
        self.train_on_lanes(individuals, lambda env, pooled: train_population(
            individuals, self.pset, env, train_episodes=algo.train_episodes, dqn=self.dqn,
            replay=self.replay, target=self.target, device=self.ctx.device,
            lamarckian=algo.lamarckian, lanes_per_individual=pooled, observe=self.observe))
        self.train_learner()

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

