"""Train a distillation teacher alone and save it (``teacher.pt`` + ``teacher.json``) for reuse
with ``teacher=file teacher.path=<folder>``:
`python scripts/train_teacher.py env=lunar teacher=ppo seed=0 +out=results/teachers/lunar_ppo`.

The teacher is trained exactly as ``algo=distill`` trains it in a run (same config, same seeds
for the same ``seed``); its frames, episodes and wall time are in its ``teacher.json``, and a
distilled run that loads it counts them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from gp_torchrl.rl.teacher import (
    TeacherError,
    check_target,
    save_teacher,
    teacher_seed,
    train_teacher,
)
from gp_torchrl.run.config import check_group_choices
from gp_torchrl.run.experiment import ConfigError, probe_env

CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


@hydra.main(config_path=CONFIG_DIR, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    out = cfg.get("out")
    if not out or cfg.get("teacher") is None or cfg.teacher.kind not in ("dqn", "ppo"):
        print("error: need teacher=dqn|ppo and +out=<folder>", file=sys.stderr)
        sys.exit(2)
    try:
        n_inputs, n_actions = probe_env(cfg.env.id)
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(cfg.seed)
    teacher = train_teacher(cfg.teacher, cfg.env.id, cfg.env.max_episode_steps, n_inputs,
                            n_actions, teacher_seed(cfg.seed), progress=print)
    save_teacher(out, teacher)
    spec = teacher.spec
    print(f"teacher: {spec.return_mean:.2f} +- {spec.return_std:.2f} on {spec.final_episodes} "
          f"episodes, {spec.frames:,} frames, {spec.wall_s / 60:.1f} min -> {out}")
    try:
        check_target(teacher, cfg.teacher.get("target_return"), out)
    except TeacherError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    try:
        check_group_choices(sys.argv[1:], CONFIG_DIR)
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    main()
