"""Policy-gradient GP (``algo=pg``): GP-DQN's loop with the Q-updates replaced by policy-gradient
updates (the thesis' future work: "Policy gradient algorithms such as REINFORCE can be easily
integrated into our framework. Instead of performing Q-updates we could perform policy-gradient
updates").

A (mu + lambda) population of policy individuals (A trees each, one per discrete action: their
outputs are the logits of a categorical policy; for a Box of A dimensions, one per dimension:
their outputs are the mean of a Gaussian whose state-independent log-std each individual learns
beside its constants, :class:`~gp_torchrl.rl.actors.GaussianHead`; the env gets the samples
clipped to the bounds, and the greedy action, the formula's, is the clipped mean). Every new
individual's constants are trained for ``train_episodes`` episodes by policy gradient
(``algo.pg.loss``: REINFORCE with a value baseline, torchrl's ``ReinforceLoss``, or PPO's
clipped objective, ``ClipPPOLoss``; advantages by torchrl's ``GAE``), then it is assessed
greedily (the argmax of its logits, or the clipped outputs) for
``eval_episodes`` episodes, and NSGA-II keeps mu of mu + lambda on (mean return, complexity),
with GP-DQN's variation, Lamarckian write-back, re-assessment and constant search
(:class:`~gp_torchrl.algorithms.algorithm.TreeLoop`).

All individuals of a generation train at once: one Forest holds their trees, one batched
critic (:class:`PopulationCritic`: a small MLP or linear value function per individual, the
baseline) their values, one env of ``[K, N]`` lanes steps them all (GP-DQN's direct loop,
:func:`~gp_torchrl.algorithms.dqn_training.collect_episodes`, with actions sampled from each
individual's own logits), and one loss call over ``[K, B]`` samples (``reduction="none"``)
gives every individual its own mean loss; their sum is backpropagated, so each individual's
gradient has its own scale, and each individual's gradient is clipped on its own
(:func:`~gp_torchrl.trees.population.clip_per_individual`). Advantages are normalised per
individual. No sample, statistic or parameter is shared between individuals: an individual
trains as it would alone (tested, bit for bit).

The order of this file is the order of the algorithm: its settings, the critic, the learner
(one generation's training), then the evolutionary loop (:class:`PG`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.data import Categorical as CategoricalSpec
from torchrl.objectives import ClipPPOLoss, ReinforceLoss, ValueEstimators

from gp_torchrl.algorithms.algorithm import RunContext, TreeLoop, TreeLoopSettings
from gp_torchrl.algorithms.dqn_training import (
    DQNSettings,
    TargetSettings,
    TrainResult,
    collect_episodes,
    lane_layout,
    trained_result,
)
from gp_torchrl.algorithms.gpdqn import GPDQN
from gp_torchrl.algorithms.injection import InjectionLoop, InjectionSettings
from gp_torchrl.rl.actors import ClipAction, GaussianHead, make_probabilistic_actor
from gp_torchrl.rl.envs import lane_vector_env
from gp_torchrl.run.config import ConfigError, Schema, from_node, group, key
from gp_torchrl.trees.forest import Forest
from gp_torchrl.trees.population import clip_per_individual, individual_means, step_rows

__all__ = ["PG", "PGConfig", "PGLearner", "PGSettings", "PopulationCritic",
           "train_population_pg"]


# --- settings -------------------------------------------------------------------------------------
PG_LOSSES = ("reinforce", "ppo")


@dataclass
class PGSettings(Schema):
    """``algo.pg``: the policy-gradient hyperparameters shared by every individual."""

    section: ClassVar[str] = "algo.pg"
    loss: str = key("reinforce", "reinforce (ReinforceLoss, a value baseline) or ppo "
                    "(ClipPPOLoss)", "str", choices=PG_LOSSES)
    gamma: float = key(0.99, "discount", "float", low=0, high=1)
    gae_lambda: float | None = key(None, "GAE lambda; null: 1.0 for reinforce (the Monte-Carlo "
                                   "return less the baseline), 0.95 for ppo", "float", low=0,
                                   high=1, null=True)
    steps_per_batch: int = key(64, "T: env steps (of all lanes) per batch of updates", "int",
                               low=1)
    epochs: int = key(1, "passes over each batch (reinforce: 1, on-policy)", "int", low=1)
    minibatches: int = key(1, "minibatches per pass (shared sample indices)", "int", low=1)
    clip_epsilon: float = key(0.2, "ppo: the ratio's clipping", "float", low=0, low_open=True)
    entropy_coeff: float = key(0.0, "ppo: the entropy bonus' weight", "float", low=0)
    lr: float = key(0.01, "Adam learning rate of the tree constants", "float", low=0,
                    low_open=True)
    critic_lr: float = key(0.01, "Adam learning rate of the critic", "float", low=0,
                           low_open=True)
    critic_hidden: int = key(32, "hidden units of each individual's critic (0: linear)", "int",
                             low=0)
    grad_clip: float = key(10.0, "per-individual gradient-norm clipping (actor and critic "
                           "each)", "float", low=0, low_open=True)
    normalize_advantage: bool = key(True, "advantages normalised per individual and batch",
                                    "bool")
    init_std: float = key(0.5, "Box actions: the Gaussian's first standard deviation, in "
                          "half-ranges of the bounds (then learned by each individual)", "float",
                          low=0, low_open=True)

    def check(self) -> None:
        if self.loss == "reinforce" and self.epochs != 1:
            raise ConfigError(f"algo.pg.epochs={self.epochs} needs algo.pg.loss=ppo: "
                              f"REINFORCE's gradient is on-policy (one pass per batch)")

    @property
    def lmbda(self) -> float:
        """GAE's lambda (``gae_lambda``, or the loss' own default)."""
        if self.gae_lambda is not None:
            return self.gae_lambda
        return 1.0 if self.loss == "reinforce" else 0.95


@dataclass
class PGConfig(TreeLoopSettings):
    """``algo`` of policy-gradient GP (conf/algo/pg.yaml)."""

    name: str = key("pg", "the algorithm (conf/algo/<name>.yaml)", "str")
    primitives: Any = key("gpdqn", "a primitive set's name or a list of primitives", "names")
    pg: PGSettings = group(PGSettings, "the policy-gradient hyperparameters")
    injection: InjectionSettings = group(InjectionSettings, "ERL's actor injection of a "
                                         "DQN-trained Q-tree learner")


# --- the critic -----------------------------------------------------------------------------------
class PopulationCritic(nn.Module):
    """K value functions, one per individual, batched: ``[K, *batch, n] -> [K, *batch, 1]``.

    ``hidden`` > 0: ``V_k(s) = w2_k . tanh(W1_k s + b1_k) + b2_k``; 0: ``V_k(s) = w_k . s +
    b_k``. Every individual starts from the same weights (one draw of the hidden layer from the
    torch stream, U(-1/sqrt(n), 1/sqrt(n)) as ``nn.Linear``; the output layer at 0, so the
    first baseline is 0), so an individual's critic does not depend on who it trains with.
    Each individual's parameters are its own rows (``[K, ...]``)."""

    def __init__(self, k: int, n_inputs: int, hidden: int, device=None):
        super().__init__()
        self.hidden = hidden
        width = hidden if hidden else n_inputs
        if hidden:
            bound = 1.0 / math.sqrt(n_inputs)
            w1 = torch.empty(n_inputs, hidden).uniform_(-bound, bound)
            b1 = torch.empty(hidden).uniform_(-bound, bound)
            self.w1 = nn.Parameter(w1.expand(k, -1, -1).clone().to(device))
            self.b1 = nn.Parameter(b1.expand(k, -1).clone().to(device))
        self.w2 = nn.Parameter(torch.zeros(k, width, device=device))
        self.b2 = nn.Parameter(torch.zeros(k, device=device))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        k = self.w2.shape[0]
        batch = observation.shape[1:-1]
        x = observation.reshape(k, -1, observation.shape[-1])  # [K, B, n]
        # (products and sums over one dim, not bmm: an individual's value is the same number
        # whatever K, as bmm's blocking for other batch counts would not guarantee)
        if self.hidden:
            x = torch.tanh((x[..., None] * self.w1[:, None]).sum(-2) + self.b1[:, None, :])
        value = (x * self.w2[:, None, :]).sum(-1) + self.b2[:, None]
        return value.reshape(k, *batch, 1)

    def rows(self) -> list[torch.Tensor]:
        """The parameters, each ``[K, ...]``: row k is individual k's."""
        return list(self.parameters())


def _clip_critic(critic: PopulationCritic, max_norm: float) -> None:
    """Each individual's critic gradient (all its parameters together) to norm at most
    ``max_norm``, in place."""
    grads = [p.grad.reshape(p.shape[0], -1) for p in critic.rows()]
    flat = torch.cat(grads, dim=1)
    clip_per_individual(flat, torch.full((flat.shape[0],), flat.shape[1]), max_norm)
    start = 0
    for p, g in zip(critic.rows(), grads, strict=True):
        p.grad.copy_(flat[:, start:start + g.shape[1]].reshape(p.shape))
        start += g.shape[1]


# --- one generation's training --------------------------------------------------------------------
# held equal to training each individual alone by tests/test_pg.py::
# test_training_k_individuals_at_once_equals_training_each_alone
class PGLearner:
    """The policy-gradient learner of a population: one Forest of the K individuals (its
    outputs the logits of torchrl's ``Categorical``, :func:`make_probabilistic_actor`), their
    :class:`PopulationCritic`, torchrl's ``ReinforceLoss`` or ``ClipPPOLoss``
    (``reduction="none"``: ``[K, B]``) with its ``GAE`` value estimator, and one Adam over the
    ``[K, C]`` constants and the critic's rows. Whatever steps the lanes hands it batches
    through :meth:`learn`."""

    def __init__(self, individuals, pset, k: int, n_inputs: int, n_actions: int,
                 settings: PGSettings, device: str | torch.device = "cpu", bounds=None):
        self.settings, self.device = settings, device
        self.forest = Forest(individuals, pset, device=device)
        # Box actions (``bounds``: (low, high)): a Gaussian over the clipped action's space
        spec = CategoricalSpec(n_actions) if bounds is None else Bounded(
            torch.tensor(bounds[0]), torch.tensor(bounds[1]), shape=(n_actions,))
        self.actor = make_probabilistic_actor(self.forest, spec=spec,
                                              init_std=settings.init_std)
        heads = [m for m in self.actor.modules() if isinstance(m, GaussianHead)]
        self.head = heads[0] if heads else None
        self.clip = None if bounds is None else ClipAction(*bounds)  # (the env's actions)
        self.critic = PopulationCritic(k, n_inputs, settings.critic_hidden, device=device)
        critic = TensorDictModule(self.critic, in_keys=["observation"],
                                  out_keys=["state_value"])
        if settings.loss == "ppo":
            self.loss = ClipPPOLoss(self.actor, critic, clip_epsilon=settings.clip_epsilon,
                                    entropy_bonus=settings.entropy_coeff > 0,
                                    entropy_coeff=settings.entropy_coeff, critic_coeff=1.0,
                                    loss_critic_type="l2", reduction="none", functional=False)
        else:
            self.loss = ReinforceLoss(self.actor, critic, loss_critic_type="l2",
                                      reduction="none", functional=False)
        self.loss.make_value_estimator(ValueEstimators.GAE, gamma=settings.gamma,
                                       lmbda=settings.lmbda)
        self.log_prob_key = self.loss.tensor_keys.sample_log_prob
        self.actor_rows = [self.forest.constants] + (
            [] if self.head is None else [self.head.log_std])
        self.optimizer = torch.optim.Adam([
            {"params": self.actor_rows, "lr": settings.lr},
            {"params": self.critic.rows(), "lr": settings.critic_lr},
        ])
        self.n_constants = torch.tensor(self.forest.n_constants, device=device)
        self.diverged = torch.zeros(k, dtype=torch.bool, device=device)
        self.updates = 0

    def sampler(self, n: int):
        """``[K*N, n]`` numpy observations -> ``[K, N]`` actions drawn from each individual's
        categorical policy (the compiled evaluator's logits, the constants as they are now;
        non-finite logits read as equal); Box: ``[K, N, A]`` Gaussian samples around the
        outputs (a non-finite output read as 0, or as the largest float)."""
        logits_of = self.forest.numpy_forward(n)
        if self.head is not None:
            def sample_box(observation: np.ndarray) -> torch.Tensor:
                loc = torch.nan_to_num(torch.from_numpy(logits_of(observation)), nan=0.0)
                with torch.no_grad():
                    scale = self.head.scale(loc.shape)
                return torch.normal(loc, scale)

            return sample_box

        def sample(observation: np.ndarray) -> torch.Tensor:
            logits = torch.from_numpy(logits_of(observation))
            logits = torch.nan_to_num(logits, nan=0.0, posinf=1e30, neginf=-1e30)
            return torch.distributions.Categorical(logits=logits).sample()

        return sample

    def to_env(self, action: torch.Tensor) -> np.ndarray:
        """The actions as the env steps with them: Box samples clipped to the bounds (as the
        greedy actions are, :class:`~gp_torchrl.rl.actors.ClipAction`)."""
        return action.numpy() if self.clip is None else self.clip.numpy(action.numpy())

    def learn(self, data: TensorDictBase, counted: torch.Tensor) -> None:
        """One batch ``[K, N, T]`` of T env steps (``[K, N]``: one step) and its counted mask:
        the behaviour policy's log-probabilities, GAE's advantages and value targets (the
        critic before this batch's updates), then ``epochs`` passes of ``minibatches``
        updates. An individual without a counted step in the batch does not learn."""
        if data.batch_dims == 2:
            data, counted = data.unsqueeze(-1), counted[..., None]
        settings, k = self.settings, data.shape[0]
        learning = counted.flatten(1).any(dim=1) & ~self.diverged
        if not learning.any():
            return
        weight = counted.to(torch.float32)
        with torch.no_grad():
            dist = self.actor.get_dist(data)
            data.set(self.log_prob_key, dist.log_prob(data["action"]))
            self.loss.value_estimator(data)
            if settings.normalize_advantage:
                data.set("advantage", _normalized(data["advantage"], weight))
        flat, weight = data.reshape(k, -1), weight.reshape(k, -1)
        size = flat.shape[1]
        for _ in range(settings.epochs):
            order = torch.randperm(size) if settings.minibatches > 1 else torch.arange(size)
            for index in order.chunk(settings.minibatches):
                self.update(flat[:, index], weight[:, index], learning)

    def update(self, batch: TensorDictBase, weight: torch.Tensor, learning: torch.Tensor
               ) -> None:
        """One gradient step on ``batch`` ``[K, B]`` (``weight``: 1 where a sample counts) for
        the ``learning`` individuals ([K] bool); the others' parameters do not move."""
        diverged = self.diverged
        weight = weight * (learning & ~diverged)[:, None]
        out = self.loss(batch)
        per_sample = sum(value for name, value in out.items() if name.startswith("loss_"))
        per_individual = individual_means(per_sample, weight, diverged)
        self.optimizer.zero_grad(set_to_none=False)
        per_individual.sum().backward()
        params = [*self.actor_rows, *self.critic.rows()]
        for p in params:
            rows = diverged.reshape(-1, *[1] * (p.dim() - 1))
            p.grad.masked_fill_(rows | ~torch.isfinite(p.grad), 0.0)
        clip_per_individual(self.forest.constants.grad, self.n_constants,
                            self.settings.grad_clip)
        if self.head is not None:  # (the log-std rows: clipped on their own, as the critic's)
            log_std = self.head.log_std
            clip_per_individual(log_std.grad, torch.full((log_std.shape[0],), log_std.shape[1]),
                                self.settings.grad_clip)
        _clip_critic(self.critic, self.settings.grad_clip)
        step_rows(self.optimizer, params, ~learning | diverged)
        self.updates += 1

    def result(self, frames: int, episodes: int, returns: torch.Tensor) -> TrainResult:
        return trained_result(self.forest, self.diverged, self.updates, frames, episodes,
                              returns)


def _normalized(advantage: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``advantage`` ``[K, N, T, 1]`` less each individual's mean over its counted samples
    (``weight`` ``[K, N, T]``), over their standard deviation."""
    w = weight.reshape(weight.shape[0], -1)
    a = advantage.reshape(w.shape)
    count = w.sum(1, keepdim=True).clamp(min=1.0)
    mean = (a * w).sum(1, keepdim=True) / count
    std = ((a - mean).pow(2) * w).sum(1, keepdim=True).div(count).sqrt()
    return ((a - mean) / (std + 1e-8)).reshape(advantage.shape)


def train_population_pg(individuals, pset, env, *, train_episodes: int, settings: PGSettings,
                        n_inputs: int, n_actions: int, device: str | torch.device = "cpu",
                        lamarckian: bool = True, lanes_per_individual: int | None = None,
                        observe=None, bounds=None) -> TrainResult:
    """Train K individuals by policy gradient for exactly ``train_episodes`` episodes each.

    ``env``: a CPU :func:`~gp_torchrl.rl.envs.make_lanes` env of batch size ``[K, N]``
    (individual k owns lanes ``[k, :]``), or, with ``lanes_per_individual`` (N), a pool of
    lanes shared by the K individuals, N at most each. Its steps are gathered by GP-DQN's
    direct loop (:func:`~gp_torchrl.algorithms.dqn_training.collect_episodes`), actions drawn
    from each individual's logits; every ``settings.steps_per_batch`` steps
    :meth:`PGLearner.learn` updates all individuals on them (GAE bootstraps from the critic
    where a batch cuts an episode or a time limit truncates it; a terminated episode is not
    bootstrapped). The trained constants are written back into ``individuals`` when
    ``lamarckian``, else into copies (``TrainResult.trained``). ``observe(batch, counted)``
    sees every batch first, unchanged (actor injection's shared replay). ``bounds``: ``(low,
    high)`` of a Box action space (None: ``n_actions`` discrete actions)."""
    vec = lane_vector_env(env)
    if vec is None or env.device not in (None, torch.device("cpu")):
        raise ValueError("policy-gradient training steps a CPU make_lanes env directly")
    k, n, individuals = lane_layout(individuals, env, lanes_per_individual, lamarckian)
    learner = PGLearner(individuals, pset, k, n_inputs, n_actions, settings, device=device,
                        bounds=bounds)
    learn = learner.learn if observe is None else (
        lambda data, counted: (observe(data, counted), learner.learn(data, counted)))
    accounts = collect_episodes(vec, learner.sampler(n), learn, k, n, train_episodes,
                                settings.steps_per_batch,
                                lanes_per_individual=lanes_per_individual,
                                to_env=learner.to_env)
    return learner.result(accounts.frames, int(accounts.completed.sum()),
                          torch.from_numpy(accounts.returns))


# --- the evolutionary loop (driven by gp_torchrl.run.experiment.run) ------------------------------
class PG(InjectionLoop, TreeLoop):
    """GP-DQN's (mu + lambda) loop with each new individual's constants trained by policy
    gradient (module docstring); fitness is the greedy return (the argmax of the logits)."""

    name = "pg"
    schema = PGConfig
    box_actions = True  # a Gaussian around each dimension's tree, the greedy action clipped

    def __init__(self, cfg: DictConfig, ctx: RunContext):
        super().__init__(cfg, ctx)
        self.pg = from_node(PGSettings, cfg.algo.pg)
        # the injected learner is a Q-tree (its argmax the policy) trained by DQN on pg's
        # transitions: GP-DQN's DQN defaults at pg's gamma, a hard target every 200 updates;
        # Box actions: a tree actor trained by TD3 at pg's gamma (injection.BoxInjector)
        self.setup_injection(cfg, DQNSettings(gamma=self.pg.gamma), TargetSettings())

    @classmethod
    def check_run(cls, values: dict) -> None:
        if values["device"] != "cpu":
            raise ConfigError("algo=pg steps its lanes on the CPU (device=cpu)")

    def _train_and_assess(self, individuals: list) -> None:
        # greedy: the argmax of the logits (make_policy_actor, as GP-DQN's of its Q-values), or
        # (Box) the outputs clipped to the bounds
        algo, ctx = self.cfg.algo, self.ctx
        bounds = None if ctx.spaces is None else (ctx.spaces.low, ctx.spaces.high)
        self.train_on_lanes(individuals, lambda env, pooled: train_population_pg(
            individuals, self.pset, env, train_episodes=algo.train_episodes, settings=self.pg,
            n_inputs=ctx.n_inputs, n_actions=ctx.n_actions, device=ctx.device,
            lamarckian=algo.lamarckian, lanes_per_individual=pooled, observe=self.observe,
            bounds=bounds))
        self.train_learner()

    @classmethod
    def episodes_needed(cls, cfg: DictConfig, generation: int) -> int:
        """GP-DQN's: ``train_episodes + eval_episodes`` per new individual, and so on."""
        return GPDQN.episodes_needed(cfg, generation)
