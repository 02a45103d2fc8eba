"""How good a MountainCar-v0 policy of a given form can be (a probe behind docs/distill.md).

MountainCar-v0's dynamics (gymnasium's ``MountainCarEnv.step``) in numpy, over a grid of start
positions (the env draws them from U(-0.6, -0.4), the velocity starts at 0), checked against
gymnasium's own env first. On them:

* the optimum: value iteration on a 901 x 701 grid of (position, velocity), its greedy policy
  simulated from the starts (what no policy of (x, v) beats, up to the grid's error);
* the best found by a random search (local steps around the best so far, restarts) in a family
  of small formulas, for each family: the argmax of three linear Q-values in (x0, x1) (what
  ``init: linear`` students are), "push right when 100 v exceeds a function of x" with that
  function linear, a bump ``c0 + c1 / (1 + c2^2 (x - c3)^2)``, a sine ``c0 + c1 sin(c2 x + c3)``,
  a sine at gravity's frequency ``c0 + c1 sin(3 x + c2)``, a parabola or a hyperbola;
* a saved teacher's greedy policy (``--teacher <folder>``);
* a run's pick (``--best <run folder>/best.json``: its trees, as the run's actor reads them).

    python scripts/probes/mountaincar_bounds.py [--starts 2000] [--iterations 3000] [--best ...]

A random search gives what it found, not the family's optimum; the seed is fixed.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

FORCE, GRAVITY, MAX_SPEED = 0.001, 0.0025, 0.07
MIN_X, MAX_X, GOAL_X, STEPS = -1.2, 0.6, 0.5, 200


def step(x, v, a):
    """One step of MountainCarEnv.step for arrays (float64, as the env's state)."""
    v = np.clip(v + (a - 1) * FORCE + np.cos(3 * x) * (-GRAVITY), -MAX_SPEED, MAX_SPEED)
    x = np.clip(x + v, MIN_X, MAX_X)
    v = np.where((x == MIN_X) & (v < 0), 0.0, v)
    return x, v, (x >= GOAL_X) & (v >= 0)


def episode_lengths(policy, starts: np.ndarray) -> np.ndarray:
    """Steps to the goal (at most 200, the time limit) from each start position; ``policy``
    maps float32 observations ``x, v`` (arrays) to actions, as the agent sees them."""
    x, v = starts.astype(np.float64), np.zeros(len(starts))
    done, steps = np.zeros(len(starts), dtype=bool), np.zeros(len(starts), dtype=np.int64)
    for _ in range(STEPS):
        a = policy(x.astype(np.float32), v.astype(np.float32))
        nx, nv, reached = step(x, v, a)
        x, v = np.where(done, x, nx), np.where(done, v, nv)
        steps += ~done
        done |= reached
    return steps


def check_against_gymnasium(policy, episodes: int = 20) -> None:
    """The simulated episode lengths equal gymnasium's MountainCar-v0's from the same starts."""
    env = gym.make("MountainCar-v0")
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        start, length, over = float(env.unwrapped.state[0]), 0, False
        while not over:
            action = int(policy(obs[:1], obs[1:])[0])
            obs, _, terminated, truncated, _ = env.step(action)
            length, over = length + 1, terminated or truncated
        simulated = int(episode_lengths(policy, np.array([start]))[0])
        if simulated != length:
            raise AssertionError(f"seed {seed}: gymnasium {length} steps, simulated {simulated}")
    env.close()


def optimal_policy(nx: int = 901, nv: int = 701, sweeps: int = 250):
    """The greedy policy of steps-to-goal value iteration on an nx x nv grid (bilinear)."""
    from scipy.ndimage import map_coordinates

    xs, vs = np.linspace(MIN_X, MAX_X, nx), np.linspace(-MAX_SPEED, MAX_SPEED, nv)
    grid_x, grid_v = np.meshgrid(xs, vs, indexing="ij")

    def coords(x, v):
        return [(x - MIN_X) / (MAX_X - MIN_X) * (nx - 1),
                (v + MAX_SPEED) / (2 * MAX_SPEED) * (nv - 1)]

    after = [step(grid_x, grid_v, a) for a in range(3)]
    value = np.zeros((nx, nv))
    for _ in range(sweeps):
        q = np.stack([1 + np.where(reached, 0, map_coordinates(value, coords(x, v), order=1,
                                                                 mode="nearest"))
                      for x, v, reached in after])
        value = q.min(0)

    def policy(x, v):
        c = coords(x.astype(np.float64), v.astype(np.float64))
        return np.stack([map_coordinates(q[a], c, order=1, mode="nearest")
                         for a in range(3)]).argmin(0)

    return policy


FAMILIES = {  # name: (number of constants, policy of the constants)
    "linear Q (argmax of 3 linear Q-values)": (9, lambda p: lambda x, v: np.argmax(np.stack(
        [p[3 * i] * x + p[3 * i + 1] * 100 * v + p[3 * i + 2] for i in range(3)]), 0)),
    "100 v > c0 + c1 x": (2, lambda p: lambda x, v: np.where(100 * v > p[0] + p[1] * x, 2, 0)),
    "100 v > c0 + c1 / (1 + (10 c2)^2 (x - c3)^2)": (4, lambda p: lambda x, v: np.where(
        100 * v > p[0] + p[1] / (1 + (10 * p[2]) ** 2 * (x - p[3]) ** 2), 2, 0)),
    "100 v > c0 + c1 sin(5 c3 x + c2)": (4, lambda p: lambda x, v: np.where(
        100 * v > p[0] + p[1] * np.sin(5 * p[3] * x + p[2]), 2, 0)),
    # smooth thresholds of 3 constants: gravity's own sine (its force is -0.0025 cos 3x), a
    # parabola, a hyperbola
    "100 v > c0 + c1 sin(3 x + c2)": (3, lambda p: lambda x, v: np.where(
        100 * v > p[0] + p[1] * np.sin(3 * x + p[2]), 2, 0)),
    "100 v > c0 + c1 x + 10 c2 x^2": (3, lambda p: lambda x, v: np.where(
        100 * v > p[0] + p[1] * x + 10 * p[2] * x * x, 2, 0)),
    "100 v > c0 + c1 / (x - c2)": (3, lambda p: lambda x, v: np.where(
        100 * v > p[0] + p[1] / (x - p[2]), 2, 0)),
}


def random_search(n: int, make, starts, iterations: int, seed: int = 2):
    """The best mean return found: a restart every 4th iteration, else a Gaussian step of
    scale 0.01, 0.1 or 0.3 around the best so far."""
    rng = np.random.default_rng(seed)
    best, best_p = -np.inf, None
    for it in range(iterations):
        if best_p is None or it % 4 == 0:
            p = rng.normal(size=n)
            if n == 4:  # (a place for the bump or the phase in the start range)
                p[3], p[1] = rng.uniform(-0.7, -0.2), 3 * abs(p[1])
        else:
            p = best_p + rng.normal(size=n) * 0.1 * rng.choice([0.1, 1.0, 3.0])
        score = -episode_lengths(make(p), starts).mean()
        if score > best:
            best, best_p = score, p
    return best, best_p


def entry_policy(path: str):
    """The greedy policy of a saved ``best.json`` (or one ``pareto.json`` entry saved alone):
    the run's own actor (:func:`~gp_torchrl.rl.policies.policy_from_entry`: parsed, never
    evaluated), on float32 observations."""
    import json

    import torch
    from tensordict import TensorDict

    from gp_torchrl.rl.policies import policy_from_entry

    with open(path, encoding="utf-8") as file:
        actor = policy_from_entry(json.load(file), "MountainCar-v0")

    def policy(x, v):
        obs = torch.from_numpy(np.stack([x, v], axis=1).astype(np.float32))[None]
        with torch.no_grad():
            return actor(TensorDict({"observation": obs}, batch_size=obs.shape[:2]))[
                "action"][0].numpy()

    return policy


def teacher_policy(folder: str):
    """The greedy policy of a saved MountainCar-v0 teacher (``load_teacher``: weights only)."""
    import torch

    from gp_torchrl.rl.teacher import load_teacher

    teacher = load_teacher(folder, env_id="MountainCar-v0", n_inputs=2, n_actions=3)

    def policy(x, v):
        with torch.no_grad():
            obs = torch.from_numpy(np.stack([x, v], axis=1).astype(np.float32))
            return teacher.outputs(obs).argmax(-1).numpy()

    return policy


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--starts", type=int, default=2000, help="evenly spaced start positions")
    parser.add_argument("--iterations", type=int, default=3000, help="random search per family")
    parser.add_argument("--best", action="append", default=[],
                        help="a saved best.json (a run's pick): its greedy policy")
    parser.add_argument("--teacher", action="append", default=[],
                        help="a saved teacher folder (teacher.json, teacher.pt): its greedy policy")
    parser.add_argument("--no-search", action="store_true", help="no random search")
    args = parser.parse_args(argv)
    starts = np.linspace(-0.6, -0.4, args.starts)
    print(f"MountainCar-v0, mean return from {args.starts} evenly spaced starts in [-0.6, -0.4]")
    push = lambda x, v: np.where(v >= 0, 2, 0)  # noqa: E731
    check_against_gymnasium(push)
    print("- simulation checked against gymnasium (20 episodes of 'push with the velocity')")
    rows = [("push with the velocity (v >= 0)", -episode_lengths(push, starts).mean(), "")]
    optimum = optimal_policy()
    rows.append(("optimum (value iteration, 901 x 701 grid)",
                 -episode_lengths(optimum, starts).mean(), ""))
    for path in args.best:
        rows.append((f"pick {path}", -episode_lengths(entry_policy(path), starts).mean(), ""))
    for folder in args.teacher:
        rows.append((f"teacher {folder}", -episode_lengths(teacher_policy(folder), starts).mean(),
                     ""))
    if not args.no_search:
        for name, (n, make) in FAMILIES.items():
            score, p = random_search(n, make, starts, args.iterations)
            rows.append((f"best found: {name}", score, " ".join(f"{c:.4g}" for c in p)))
    print("| policy | mean return | constants |\n|---|---|---|")
    for name, score, constants in rows:
        print(f"| {name} | {score:.2f} | {constants} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
