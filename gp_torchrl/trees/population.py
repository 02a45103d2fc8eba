"""K individuals on K envs, in other people's TorchRL loops; random Forests from an env's specs.

A population Forest of K individuals reads ``[K, *batch, n]``: on a ``SerialEnv(K, make_env)``,
a ``ParallelEnv(K, make_env)`` or any env of batch size ``[K, ...]`` (a gymnasium vector env of
K lanes through ``GymWrapper``), env k is bound to individual k. The actors of
:mod:`gp_torchrl.rl.actors` take such an env (``make_q_actor(forest, env=env)``). The training loop
then needs three reshapes, which this module names:

1. :func:`replay_rows`: a collector batch ``[K, *lanes, T]`` -> rows ``[T * lanes, K]``: one row
   per time step, its K entries one per individual, so that a ``TensorDictReplayBuffer`` samples
   whole rows and never mixes individuals.
2. :func:`individual_major`: a sampled ``[B, K]`` -> ``[K, B]``, the Forest's layout.
3. :func:`per_individual_loss`: ``DQNLoss(reduction="none")``'s ``[K, B]`` loss -> ``[K]``, one
   mean per individual; ``.sum()`` of it backpropagates each individual on its own scale (the
   mean over all K would divide every gradient by K); :func:`clip_per_individual` clips each
   individual's gradient on its own, whatever the padding of the others.

:func:`linear_forest` (the drop-in that learns) and :func:`random_forest` (random structure)
build trees for an env's observation and action specs: one tree per discrete action, or one
float tree per dimension of a continuous ``Bounded`` action (a Box: clip its outputs with
:func:`gp_torchrl.rl.actors.make_deterministic_actor` or
:func:`~gp_torchrl.rl.actors.make_policy_actor`; ``make_q_actor`` is for discrete actions only).
"""

from __future__ import annotations

import random

import torch
from deap import gp
from tensordict import TensorDictBase

# (the one upward import, listed in tests/test_structure.py: random_forest(env) reads a TorchRL
# env's action spec with the actors' spec helpers)
from gp_torchrl.rl.actors import action_count, leaf_action_spec  # noqa: I001
from gp_torchrl.trees.evolution import linear_population
from gp_torchrl.trees.forest import Forest
from gp_torchrl.trees.primitives import make_pset

__all__ = ["clip_per_individual", "individual_major", "individual_means", "linear_forest",
           "per_individual_loss", "random_forest", "replay_rows", "step_rows"]


def replay_rows(data: TensorDictBase, n_individuals: int) -> TensorDictBase:
    """``[K, *lanes, T]`` collector data -> ``[T * prod(lanes), K]`` replay rows.

    ``data`` is what a ``Collector`` yields for an env of batch size ``[K, *lanes]`` (time last).
    Row order: time-major, then lanes. Each row holds one transition of every individual.
    """
    if data.batch_dims < 2 or data.batch_size[0] != n_individuals:
        raise ValueError(
            f"collector data must be [K={n_individuals}, *lanes, T], got {list(data.batch_size)}"
        )
    moved = data.permute(*range(data.batch_dims - 1, 0, -1), 0)  # [T, *lanes reversed, K]
    return moved.reshape(-1, n_individuals)


def individual_major(sample: TensorDictBase) -> TensorDictBase:
    """A sampled batch of replay rows ``[B, K]`` -> ``[K, B]`` (individual k's transitions in
    row k), the layout a population Forest and its ``DQNLoss`` take."""
    if sample.batch_dims != 2:
        raise ValueError(f"replay rows must be [B, K], got {list(sample.batch_size)}")
    return sample.transpose(0, 1)


def per_individual_loss(loss: TensorDictBase | torch.Tensor, key: str = "loss") -> torch.Tensor:
    """``[K, B]`` elementwise loss (``DQNLoss(..., reduction="none")``'s ``"loss"``) -> ``[K]``
    means. Sum them for ``backward()``: each individual's constants get the gradient of its
    own mean loss."""
    value = loss[key] if isinstance(loss, TensorDictBase) else loss
    if value.dim() < 2:
        raise ValueError(
            f"a per-sample loss [K, B] is needed (reduction='none'), got shape {tuple(value.shape)}"
        )
    return value.reshape(value.shape[0], -1).mean(dim=1)


def clip_per_individual(grad: torch.Tensor, n_constants: torch.Tensor, max_norm: float) -> None:
    """Scale each row of ``grad [K, C_max]`` (an individual) to norm at most ``max_norm``, in
    place. The norm runs over the row's own ``n_constants`` as a running sum in their order
    (``cumsum``), so it is the same number whatever the padding of the other individuals: an
    individual's clipping, like the rest of its fit, does not depend on who it is fitted with
    (a plain row norm's vectorised reduction rounds differently for other row lengths)."""
    running = grad.pow(2).cumsum(1)
    last = running.gather(1, (n_constants - 1).clamp(min=0)[:, None])[:, 0]
    norms = torch.where(n_constants > 0, last, 0.0).sqrt()[:, None]
    grad.mul_((max_norm / (norms + 1e-6)).clamp(max=1.0))



def individual_means(per_sample: torch.Tensor, weight: torch.Tensor,
                     diverged: torch.Tensor) -> torch.Tensor:
    """``[K, B]`` per-sample losses -> ``[K]``: each individual's mean over its samples of
    weight (``[K, B]``; 0 for a sample that does not count). An individual whose mean is not
    finite is marked in ``diverged`` (``[K]`` bool, in place) and gets 0, so that ``.sum()``
    of the means backpropagates every other individual as before."""
    means = (per_sample * weight).sum(1) / weight.sum(1).clamp(min=1.0)
    bad = ~torch.isfinite(means)
    if bad.any():
        diverged.logical_or_(bad)
        means = torch.where(bad, 0.0, means)
    return means


def step_rows(optimizer: torch.optim.Optimizer, params, frozen: torch.Tensor) -> None:
    """``optimizer.step()`` with the rows (individuals) ``frozen`` (``[K]`` bool) of every
    parameter ``[K, ...]`` of ``params`` left as they were (Adam's momentum would otherwise
    move an individual that has stopped learning)."""
    kept = [p.detach()[frozen] for p in params] if frozen.any() else None  # (copies)
    optimizer.step()
    if kept is not None:
        with torch.no_grad():
            for p, rows in zip(params, kept, strict=True):
                p[frozen] = rows


def _spec_sizes(env, observation_spec, action_spec, observation_key: str, name: str):
    """``(n_inputs, n_outputs)``: the observation's last dim, and the number of discrete
    actions or of a Box's dimensions."""
    if env is not None:
        observation_spec = env.observation_spec
        action_spec = env.full_action_spec
    if observation_spec is None or action_spec is None:
        raise ValueError(f"{name} needs env= or both observation_spec= and action_spec=")
    obs = observation_spec[observation_key] if observation_key in observation_spec.keys() else (
        observation_spec)
    return int(obs.shape[-1]), action_count(leaf_action_spec(spec=action_spec))


def _n_individuals(n_individuals: int | None) -> int:
    k = 1 if n_individuals is None else int(n_individuals)
    if k < 1:
        raise ValueError(f"n_individuals must be >= 1, got {n_individuals}")
    return k


def _quadratic_population(pset, k: int, n_outputs: int) -> list[list[gp.PrimitiveTree]]:
    """``k`` individuals of ``n_outputs`` trees ``sum_i c * x_i + sum_{i<=j} c * x_i * x_j + c``
    (a balanced ``add``), constants drawn from ``pset``'s ephemeral (Python's ``random``)."""
    prims = {p.name: p for p in pset.primitives.get(float, ())}
    if "add" not in prims or "mul" not in prims:
        raise ValueError("linear_forest needs the primitives add and mul")
    const = next(t for t in pset.terminals[float] if isinstance(t, gp.MetaEphemeral))
    inputs = {t.name: t for t in pset.terminals[float] if getattr(t, "name", None)
              in pset.arguments}
    xs = [inputs[name] for name in pset.arguments]
    mul, add = prims["mul"], prims["add"]

    def balanced_sum(parts: list[list]) -> list:
        if len(parts) == 1:
            return parts[0]
        half = (len(parts) + 1) // 2
        return [add, *balanced_sum(parts[:half]), *balanced_sum(parts[half:])]

    def tree() -> gp.PrimitiveTree:
        parts = [[mul, const(), x] for x in xs]
        parts += [[mul, const(), mul, xs[i], xs[j]] for i in range(len(xs))
                  for j in range(i, len(xs))]
        return gp.PrimitiveTree(balanced_sum([*parts, [const()]]))

    return [[tree() for _ in range(n_outputs)] for _ in range(k)]


def linear_forest(
    env=None,
    n_individuals: int | None = None,
    *,
    observation_spec=None,
    action_spec=None,
    observation_key: str = "observation",
    primitives: str = "gpdqn",
    degree: int = 1,
    seed: int = 0,
    device: torch.device | str | None = None,
) -> Forest:
    """A Forest whose trees are linear in every input, the drop-in for an MLP that learns:
    each output ``a`` is ``c_a0 * x0 + ... + c_a{n-1} * x{n-1} + c_a`` (a balanced ``add`` of
    ``mul(c, x_i)`` over all ``n_inputs`` and a bias), so its ``(n_inputs + 1) * A``
    trainable constants can express any linear policy (logits, Q-values or Box actions).
    ``degree=2`` adds every product ``c * x_i * x_j`` (``i <= j``): still linear in the
    constants, ``(n + 1) * (n + 2) / 2`` of them per tree, a quadratic form over the inputs
    (the shape of a linear-quadratic regulator's value function, for Q-values).

    Sizes are read as in :func:`random_forest` (one tree per discrete action, one per Box
    dimension); ``n_individuals=None``: one individual, batch-first (``single=True``); an int
    K: a population of K. Constants are drawn as ``torch.nn.Linear``'s default init bounds
    them: uniform in ``[-1/sqrt(n_inputs), 1/sqrt(n_inputs)]``, from
    ``torch.Generator().manual_seed(seed)`` (no global random state touched), and written
    into the trees. The primitive set ``make_pset(n_inputs, primitives)`` (it needs ``add``,
    ``mul`` and constants) is the one evolution or printing then uses.
    """
    n_inputs, n_outputs = _spec_sizes(env, observation_spec, action_spec, observation_key,
                                      "linear_forest")
    k = _n_individuals(n_individuals)
    if degree not in (1, 2):
        raise ValueError(f"linear_forest: degree must be 1 or 2, got {degree}")
    pset = make_pset(n_inputs, primitives)
    state = random.getstate()
    try:  # (the structure is fixed: random only draws placeholder constants, replaced below)
        random.seed(seed)
        if degree == 1:
            individuals = linear_population(pset, k, n_outputs, terms=[n_inputs, n_inputs])
        else:
            individuals = _quadratic_population(pset, k, n_outputs)
    finally:
        random.setstate(state)
    forest = Forest(individuals, pset, device=device, single=n_individuals is None)
    bound = 1.0 / n_inputs ** 0.5
    generator = torch.Generator().manual_seed(seed)
    init = torch.empty(forest.constants.shape, dtype=torch.float64)
    init.uniform_(-bound, bound, generator=generator)
    with torch.no_grad():
        forest.constants.copy_(init)
    forest.write_back()
    return forest


def random_forest(
    env=None,
    n_individuals: int | None = None,
    *,
    observation_spec=None,
    action_spec=None,
    observation_key: str = "observation",
    primitives: str = "gpdqn",
    min_depth: int = 1,
    max_depth: int = 3,
    seed: int = 0,
    device: torch.device | str | None = None,
) -> Forest:
    """A Forest of random trees for ``env`` (or its ``observation_spec`` and ``action_spec``):
    ``n_inputs`` from the observation's last dim, one tree per discrete action, or, for a
    continuous ``Bounded`` action spec (a Box), one float tree per action dimension.

    Random small trees read few inputs and hold few constants (seed 0 on CartPole: "push right
    iff x2 > 0"), so training their constants rarely makes a good policy: for a drop-in that
    learns, :func:`linear_forest`. These are the start of an evolution's search.

    ``n_individuals=None``: one individual, batch-first (``single=True``), a drop-in for an MLP;
    an int K: a population of K. Trees are DEAP's ramped half-and-half (depths ``min_depth`` to
    ``max_depth``) over ``make_pset(n_inputs, primitives)``, drawn from ``random.Random(seed)``
    (the global ``random`` state is left as it was).
    """
    n_inputs, n_actions = _spec_sizes(env, observation_spec, action_spec, observation_key,
                                      "random_forest")
    k = _n_individuals(n_individuals)
    pset = make_pset(n_inputs, primitives)
    state = random.getstate()
    try:
        random.seed(seed)
        individuals = [
            [gp.PrimitiveTree(gp.genHalfAndHalf(pset, min_depth, max_depth))
             for _ in range(n_actions)]
            for _ in range(k)
        ]
    finally:
        random.setstate(state)
    return Forest(individuals, pset, device=device, single=n_individuals is None)
