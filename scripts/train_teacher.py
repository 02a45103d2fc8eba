"""Train a distillation teacher alone and save it (``teacher.pt`` + ``teacher.json``) for reuse
with ``teacher=file teacher.path=<folder>``:
`python scripts/train_teacher.py env=lunar teacher=ppo seed=0 +out=results/teachers/lunar_ppo`.

The teacher is trained exactly as ``algo=distill`` trains it in a run (same config, same seeds
for the same ``seed``); its frames, episodes and wall time are in its ``teacher.json``, and a
distilled run that loads it counts them. A Box action space (``env.id=Pendulum-v1``) takes
``teacher=sac`` or ``teacher=ppo``.

Before any training the teacher config is checked against its schema, the env's spaces against
the teacher kind, and ``+out`` must be a folder that can be made and written (one ``error:``
line, exit 2). ``env.workers=W`` > 1 steps its training lanes in a TorchRL ``ParallelEnv`` of W
processes (``teacher.envs`` a multiple of W), to the same teacher as W = 1. While it trains, a
checkpoint in ``<out>/checkpoint/`` is written at every greedy measure: the same command after a
kill resumes there (on any W), to the same teacher; it is removed once the teacher is saved.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from gp_torchrl.rl.env_config import EnvConfig
from gp_torchrl.rl.teacher import (
    TRAINED_KINDS,
    TeacherError,
    check_target,
    env_spaces,
    save_teacher,
    teacher_seed,
    teacher_settings,
)
from gp_torchrl.rl.teacher_lanes import check_shards
from gp_torchrl.rl.teacher_train import train_to_target
from gp_torchrl.run.config import (
    ConfigError,
    check_group_choices,
    check_override_grammar,
    from_node,
)
from gp_torchrl.run.files import os_fault, output_problem

CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


def checked(cfg: DictConfig):
    """(the env's spaces, the out folder, env.workers) once the config is fit to train;
    ConfigError or TeacherError (one line) otherwise."""
    out, node = cfg.get("out"), cfg.get("teacher")
    if not out or node is None or node.get("kind") not in TRAINED_KINDS:
        raise ConfigError(f"need teacher={'|'.join(TRAINED_KINDS)} and +out=<folder>")
    settings = teacher_settings(node)
    env = from_node(EnvConfig, cfg.env, "env")
    seed = cfg.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ConfigError(f"seed must be an integer >= 0 and < 2**63, got {seed!r}")
    spaces = env_spaces(env.id)
    if spaces.box and settings.kind == "dqn":
        raise ConfigError(f"teacher=dqn needs a Discrete action space; {env.id}'s is a Box "
                          f"(teacher=sac or ppo)")
    if not spaces.box and settings.kind == "sac":
        raise ConfigError(f"teacher=sac needs a Box action space; {env.id}'s is Discrete "
                          f"(teacher=dqn or ppo)")
    check_shards(settings.envs, env.workers)
    problem = output_problem(out, folder=True)
    if problem is not None:
        raise ConfigError(f"+out={out}: {problem}")
    return spaces, Path(out), env.workers


def fail(error: Exception) -> None:
    print(f"error: {str(error).splitlines()[0] if str(error) else error!r}", file=sys.stderr)
    sys.exit(2)


@hydra.main(config_path=CONFIG_DIR, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        spaces, out, workers = checked(cfg)
    except (ConfigError, TeacherError) as error:
        fail(error)
    torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(cfg.seed)
    progress = True if cfg.get("progress", True) else lambda p: print(
        f"teacher {cfg.teacher.kind}: {p.frames:,} frames, greedy {p.last_return:.1f} "
        f"(best {p.best_return:.1f})", flush=True)
    try:
        teacher, failed = train_to_target(  # (teacher.attempts trainings at most)
            cfg.teacher, cfg.env.id, cfg.env.max_episode_steps, spaces.n_inputs,
            spaces.n_actions, teacher_seed(cfg.seed), progress=progress,
            checkpoint_dir=out / "checkpoint", workers=workers)
        save_teacher(out, teacher)
    except TeacherError as error:  # (a checkpoint of another training, or a damaged one)
        fail(error)
    except OSError as error:  # disk full, read-only: the checkpoint resumes the training
        message = os_fault(error)
        if message is None:
            raise
        print(f"error: {message.replace('run folder', 'out folder')}", file=sys.stderr)
        sys.exit(1)
    shutil.rmtree(out / "checkpoint", ignore_errors=True)
    spec = teacher.spec
    print(f"teacher: {spec.return_mean:.2f} +- {spec.return_std:.2f} on {spec.final_episodes} "
          f"episodes, {spec.frames:,} frames, {spec.wall_s / 60:.1f} min -> {out}")
    for i, record in enumerate(failed, 1):  # (teacher.attempts: those below target before it)
        print(f"  (attempt {i}: {record['return_mean']:.2f}, {record['frames']:,} frames, "
              f"{record['wall_s'] / 60:.1f} min: below target, trained again)")
    try:
        check_target(teacher, cfg.teacher.get("target_return"), str(out),
                     attempts=len(failed) + 1)
    except TeacherError as error:
        fail(error)


if __name__ == "__main__":
    try:  # before Hydra: its grammar's errors and group choices conf/ lacks, in one line
        check_override_grammar(sys.argv[1:])
        check_group_choices(sys.argv[1:], CONFIG_DIR)
    except ConfigError as error:
        fail(error)
    main()
