"""Re-measure saved individuals: `python scripts/evaluate.py RUN/best.json episodes=100`.

    python scripts/evaluate.py results/cartpole_gpdqn/seed0/best.json episodes=100
    python scripts/evaluate.py RUN/pareto.json env=lunar episodes=20 index=0 video=lunar.gif

Arguments after the file are key=value:
  env=NAME|ID     a conf/env name (cartpole, mountaincar, lunar) or a Gymnasium id; default: the
                  entry's "env" field (a conf/env name's max_episode_steps applies)
  episodes=N      greedy episodes per individual (default 100), on min(N, 50) parallel lanes
  seed=S          base seed of the episodes (default 12345, distinct from the training seeds)
  index=I         only entry I of a pareto.json list (default: every entry)
  video=PATH      render one episode (the first measured one, lane 0) headless into PATH:
                  .gif, or .mp4 when imageio-ffmpeg is installed
  video_steps=T   render at most T steps of that episode (default: all of it)

Prints, per individual, the mean and std of the return and the share of solved episodes (return
>= the env's reward_threshold from the Gymnasium registry). Bad input gets one "error: ..." line
on stderr and exit status 2. The file is parsed, never evaluated (no eval, no unpickling).
"""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # pygame's greeting on stdout
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # headless rendering
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from gp_torchrl.rl.assessment import assess  # noqa: E402
from gp_torchrl.rl.envs import lane_seeds, make_lanes  # noqa: E402
from gp_torchrl.rl.policies import policy_from_entry  # noqa: E402
from gp_torchrl.run.files import output_problem  # noqa: E402

ENV_CONF_DIR = Path(__file__).resolve().parent.parent / "conf" / "env"
DEFAULT_SEED = 12345
MAX_LANES = 50
SOLVED_FALLBACK = {"CartPole-v1": 475.0, "MountainCar-v0": -110.0, "LunarLander-v3": 200.0}
"""Solved thresholds used where the Gymnasium registry has no ``reward_threshold``."""
KEYS = ("env", "episodes", "seed", "index", "video", "video_steps")
MAX_FILE_BYTES = 64 << 20
"""Largest entries file read (a 210 MB tree string is refused before it is parsed)."""


class InputError(Exception):
    """Bad input: reported as one ``error:`` line, exit status 2."""


@dataclass
class Options:
    path: Path
    env: str | None = None
    episodes: int = 100
    seed: int = DEFAULT_SEED
    index: int | None = None
    video: Path | None = None
    video_steps: int | None = None


def _int(key: str, text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise InputError(f"{key} must be an integer, got {text!r}") from None
    if value < minimum:
        raise InputError(f"{key} must be >= {minimum}, got {value}")
    return value


def parse_args(argv: list[str]) -> Options:
    """``FILE key=value ...`` -> Options; InputError for anything else."""
    if not argv or "=" in argv[0]:
        raise InputError("usage: evaluate.py FILE.json [env=..] [episodes=..] [seed=..] "
                         "[index=..] [video=out.gif] [video_steps=..]")
    options = Options(Path(argv[0]))
    seen = set()
    for arg in argv[1:]:
        key, sep, value = arg.partition("=")
        if not sep:
            raise InputError(f"expected key=value, got {arg!r} (keys: {', '.join(KEYS)})")
        if key not in KEYS:
            raise InputError(f"unknown argument {key!r} (keys: {', '.join(KEYS)})")
        if key in seen:
            raise InputError(f"{key} given twice")
        seen.add(key)
        if key == "env":
            if not value:
                raise InputError("env must not be empty")
            options.env = value
        elif key == "episodes":
            options.episodes = _int(key, value, 1)
        elif key == "seed":
            options.seed = _int(key, value, 0)
        elif key == "index":
            options.index = _int(key, value, 0)
        elif key == "video_steps":
            options.video_steps = _int(key, value, 1)
        else:
            options.video = Path(value)
    if options.video is not None:
        suffix = options.video.suffix.lower()
        if suffix == ".mp4":
            try:
                import imageio_ffmpeg  # noqa: F401
            except ImportError:
                raise InputError("video=*.mp4 needs imageio-ffmpeg (pip install imageio-ffmpeg); "
                                 "or write a .gif") from None
        elif suffix != ".gif":
            raise InputError(f"video must end in .gif or .mp4, got {str(options.video)!r}")
        problem = output_problem(options.video)  # before any episode runs
        if problem is not None:
            raise InputError(f"video={options.video}: {problem}")
    return options


def load_entries(path: Path) -> list[dict]:
    """The entries of a best.json (one), pareto.json (a list) or ``{"individuals": [..]}``."""
    try:
        if path.stat().st_size > MAX_FILE_BYTES:  # (refused before it is read or parsed)
            raise InputError(f"{path}: larger than {MAX_FILE_BYTES >> 20} MiB, not a file of "
                             f"entries")
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"{path}: cannot read: {error}") from None
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as error:
        raise InputError(f"{path}: malformed JSON: {error}") from None
    entries = data
    if isinstance(data, dict):
        entries = data["individuals"] if "individuals" in data else [data]
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{path}: expected an entry or a non-empty list of entries")
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise InputError(f"{path}: entry {i} is {type(entry).__name__}, not a JSON object")
    return entries


def conf_envs() -> dict[str, dict]:
    """conf/env/*.yaml by name: ``{name: {"id": .., "max_episode_steps": ..}}``."""
    envs = {}
    for file in sorted(ENV_CONF_DIR.glob("*.yaml")):
        node = OmegaConf.to_container(OmegaConf.load(file))
        envs[file.stem] = node
    return envs


def resolve_env(value: str) -> tuple[str, int | None]:
    """(Gymnasium id, max_episode_steps) of a conf/env name or a registered Gymnasium id."""
    envs = conf_envs()
    if value in envs:
        return str(envs[value]["id"]), envs[value].get("max_episode_steps")
    if value in gym.registry:
        for node in envs.values():  # the project's time limit for its own envs
            if node.get("id") == value:
                return value, node.get("max_episode_steps")
        return value, None
    raise InputError(
        f"unknown env {value!r}: neither a conf/env name ({', '.join(envs)}) nor a registered "
        f"Gymnasium id"
    )


def solved_threshold(env_id: str) -> float | None:
    """The env's ``reward_threshold`` from the Gymnasium registry, else :data:`SOLVED_FALLBACK`."""
    threshold = gym.spec(env_id).reward_threshold
    if threshold is None:
        threshold = SOLVED_FALLBACK.get(env_id)
    return None if threshold is None else float(threshold)


def measure(actor, env_id: str, max_steps: int | None, episodes: int, seed: int) -> np.ndarray:
    """Returns of ``episodes`` greedy episodes on ``min(episodes, 50)`` lanes seeded ``seed``."""
    env = make_lanes(env_id, 1, min(episodes, MAX_LANES), seed=seed, max_episode_steps=max_steps)
    try:
        return assess(env, actor, episodes).returns[0].numpy()
    finally:
        env.close()


def render_episode(actor, env_id: str, max_steps: int | None, seed: int, path: Path,
                   video_steps: int | None) -> tuple[int, float, bool]:
    """Render one greedy episode (lane 0's first: the same seed) into ``path``.

    Returns (frames written, return of the rendered steps, whether the episode ended)."""
    import imageio.v2 as imageio_v2
    import imageio.v3 as imageio_v3

    env = gym.make(env_id, render_mode="rgb_array", max_episode_steps=max_steps)
    try:
        fps = int(env.metadata.get("render_fps") or 30)
        obs, _ = env.reset(seed=lane_seeds(seed, 1)[0])
        frames, total, done, steps = [env.render()], 0.0, False, 0
        with torch.no_grad():
            while not done and (video_steps is None or steps < video_steps):
                observation = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
                td = TensorDict({"observation": observation.reshape(1, 1, -1)}, batch_size=[1, 1])
                action = actor(td)["action"].reshape(-1)  # (the actor's, clipped for Box)
                if isinstance(env.action_space, gym.spaces.Box):
                    obs, reward, terminated, truncated, _ = env.step(
                        action.numpy().astype(env.action_space.dtype))
                else:
                    obs, reward, terminated, truncated, _ = env.step(int(action[0]))
                total += float(reward)
                done = bool(terminated or truncated)
                steps += 1
                frames.append(env.render())
    finally:
        env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        imageio_v3.imwrite(path, np.stack(frames), extension=".gif", duration=1000 / fps, loop=0)
    else:
        imageio_v2.mimwrite(path, frames, fps=fps)
    return len(frames), total, done


def _describe(returns: np.ndarray, threshold: float | None) -> str:
    text = f"mean {returns.mean():.2f}  std {returns.std():.2f}"
    text += f"  min {returns.min():.2f}  max {returns.max():.2f}"
    if threshold is None:
        return text + "  solved n/a (no reward_threshold)"
    solved = int((returns >= threshold).sum())
    share = 100 * solved / len(returns)
    return text + f"  solved {solved}/{len(returns)} ({share:.0f}%, return >= {threshold:g})"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    # everything that can be wrong with the input is checked before any episode runs
    try:
        options = parse_args(argv)
        entries = load_entries(options.path)
        indices = list(range(len(entries)))
        if options.index is not None:
            if options.index >= len(entries):
                raise InputError(f"index={options.index} but {options.path} holds "
                                 f"{len(entries)} entr{'y' if len(entries) == 1 else 'ies'}")
            indices = [options.index]
        jobs = []
        for i in indices:
            entry = entries[i]
            where = f"{options.path}: entry {i}"
            env_name = options.env if options.env is not None else entry.get("env")
            if not isinstance(env_name, str) or not env_name:
                raise InputError(f"{where} has no 'env' field: give env=NAME")
            env_id, max_steps = resolve_env(env_name)
            try:
                actor = policy_from_entry(entry, env_id)
            except ValueError as error:
                raise InputError(f"{where}: {error}") from None
            jobs.append((i, entry, env_id, max_steps, actor))
    except InputError as error:
        print(f"error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2

    torch.set_num_threads(1)
    for n, (i, entry, env_id, max_steps, actor) in enumerate(jobs):
        returns = measure(actor, env_id, max_steps, options.episodes, options.seed)
        label = f"{options.path}" + (f" entry {i}" if len(entries) > 1 else "")
        print(f"{label}: {entry.get('algo', '?')}, complexity {entry.get('complexity', '?')}, "
              f"on {env_id}")
        print(f"  {len(returns)} episodes (seed {options.seed}): "
              f"{_describe(returns, solved_threshold(env_id))}")
        saved = entry.get("return_mean")
        if isinstance(saved, (int, float)) and math.isfinite(saved):
            print(f"  saved: {saved:.2f} +- {float(entry.get('return_std', float('nan'))):.2f} "
                  f"over {entry.get('episodes', '?')} episodes")
        formula = entry.get("formula")
        if isinstance(formula, list):
            print("  formula: " + "; ".join(str(f) for f in formula))
        if options.video is not None and n == 0:
            frames, total, done = render_episode(
                actor, env_id, max_steps, options.seed, options.video, options.video_steps
            )
            status = "the whole episode" if done else f"its first {frames - 1} steps"
            print(f"  video: {options.video} ({frames} frames rendered, {status}, "
                  f"return {total:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
