"""Train one run from the Hydra config: `python scripts/train.py env=lunar algo=gpdqn seed=0`.

Sweeps: `python scripts/train.py -m env=cartpole seed=0,1,2,3,4`. Outputs (stats.csv, pareto.json,
best.json, checkpoint.json, the resolved config in .hydra/) land in the Hydra run folder.
"""

from __future__ import annotations

import logging
import shutil
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from gp_torchrl.rl.envs import EnvWorkerError
from gp_torchrl.run.config import check_group_choices, check_override_grammar
from gp_torchrl.run.experiment import ConfigError, RunFolderBusy, run, validate
from gp_torchrl.run.files import atomic_write_bytes, os_fault

CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


HYDRA_FILES = {".hydra", "train.log"}  # what Hydra puts in a run folder before main() runs
# (conf/config.yaml sets hydra.output_subdir: null, so Hydra itself writes no .hydra/: main()
# writes that record once the run folder is accepted, write_record; a refused command leaves a
# folder's earlier record as it was)


def write_record(cfg: DictConfig, out_dir: Path) -> None:
    """``.hydra/config.yaml``, ``hydra.yaml`` and ``overrides.yaml`` (what Hydra's own
    ``output_subdir`` would hold), each written atomically (run/files.py)."""
    hydra_cfg = HydraConfig.get()
    folder = out_dir / ".hydra"
    folder.mkdir(exist_ok=True)
    for name, node in (("config.yaml", cfg), ("hydra.yaml", {"hydra": hydra_cfg}),
                       ("overrides.yaml", hydra_cfg.overrides.task)):
        text = OmegaConf.to_yaml(node if OmegaConf.is_config(node) else OmegaConf.create(node))
        atomic_write_bytes(folder / name, text.encode())


def fail(message: str, out_dir: Path, fresh: bool) -> None:
    """One line on stderr, exit 2; a run folder that Hydra made for this job alone goes away
    (nothing half-written), one that holds an earlier run is left as it is."""
    if fresh:
        shutil.rmtree(out_dir, ignore_errors=True)
        cwd = Path.cwd().resolve()
        for parent in out_dir.resolve().parents:  # (the empty folders Hydra made above it)
            if parent == cwd or cwd not in parent.parents:
                break
            try:
                parent.rmdir()
            except OSError:  # not empty: an earlier run's
                break
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


@hydra.main(config_path=CONFIG_DIR, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    logging.raiseExceptions = False  # (train.log on a full disk: no "Logging error" traceback)
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    fresh = all(path.name in HYDRA_FILES for path in out_dir.iterdir())
    try:
        validate(cfg)
    except ConfigError as error:
        fail(str(error), out_dir, fresh)
    total = cfg.evolution.generations + 1
    max_frames = cfg.evolution.get("max_frames")  # (a frame budget may end the run sooner)
    with tqdm(total=total, desc=f"{cfg.algo.name} {cfg.env.id} seed {cfg.seed}",
              disable=not cfg.progress, unit="gen") as bar:
        def progress(row: dict) -> None:
            budget = {} if max_frames is None else {
                "frames": f"{row['frames']:,}/{max_frames:,}"}
            bar.set_postfix(episodes=row["episodes"], **budget,
                            best=f"{row['best_return']:.1f}", complexity=row["best_complexity"])
            bar.update(1)

        try:
            result = run(cfg, out_dir, progress, accepted=lambda: write_record(cfg, out_dir))
        except ConfigError as error:  # e.g. a checkpoint of another config in the folder
            # (a folder another run holds is never removed, even if it looked fresh)
            fail(str(error), out_dir, fresh and not isinstance(error, RunFolderBusy))
        except EnvWorkerError as error:  # the run stops; its last checkpoint.json resumes it
            print(f"error: {error}; the run stopped: the same command resumes it from its last "
                  f"checkpoint", file=sys.stderr)
            sys.exit(1)
        except OSError as error:  # disk full, a read-only folder: every write is atomic
            message = os_fault(error)
            if message is None:
                raise
            print(f"error: {message}", file=sys.stderr)
            sys.exit(1)
    best = result["best"]
    print(f"best: return {best['return_mean']:.2f} +- {best['return_std']:.2f} over "
          f"{best['episodes']} episodes, complexity {best['complexity']}: {best['formula']}")


def env_file_for(overrides: list[str], conf_dir: str | Path = CONFIG_DIR) -> list[str]:
    """``overrides`` with the env group chosen for an ``env.id=X`` given without ``env=``: the
    conf/env file of that id (its name and tuned settings), else ``env=gym`` (the schema's
    defaults, the run folder named after the id): the defaults' CartPole and its tuned settings
    are never applied to another id."""
    if any(arg.lstrip("+~").startswith("env=") for arg in overrides):
        return overrides
    ids = [arg.split("=", 1)[1] for arg in overrides if arg.lstrip("+").startswith("env.id=")]
    if len(ids) != 1 or "," in ids[0]:
        return overrides
    for path in sorted(Path(conf_dir, "env").glob("*.yaml")):
        if OmegaConf.load(path).get("id") == ids[0]:
            return [f"env={path.stem}", *overrides]
    return ["env=gym", *overrides]


def check_teacher_kind(overrides: list[str], conf_dir: str | Path = CONFIG_DIR) -> None:
    """``teacher.<key>=`` without ``teacher=`` on an env whose ``teacher=auto`` is the schema's
    defaults (no ``conf/teacher/tuned/auto_<env>.yaml``): one line naming the fix, instead of
    Hydra's several lines about a key not in the struct."""
    if any(arg.lstrip("+~").startswith("teacher=") for arg in overrides):
        return
    keys = [arg.split("=", 1)[0] for arg in overrides if arg.startswith("teacher.")]
    envs = [arg.split("=", 1)[1] for arg in overrides if arg.startswith("env=")] or ["cartpole"]
    if keys and "," not in envs[0] and not Path(
            conf_dir, "teacher", "tuned", f"auto_{envs[0]}.yaml").is_file():
        raise ConfigError(f"{keys[0]}: teacher=auto gives env={envs[0]} the schema's defaults "
                          f"of sac (Box actions) or ppo; to change a setting, name the kind "
                          f"(teacher=sac or teacher=ppo {keys[0]}=...)")


if __name__ == "__main__":
    try:  # before Hydra: its grammar's errors, and group choices conf/ lacks, in one line
        check_override_grammar(sys.argv[1:])
        sys.argv[1:] = env_file_for(sys.argv[1:])
        check_teacher_kind(sys.argv[1:])
        check_group_choices(sys.argv[1:], CONFIG_DIR)
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    main()
