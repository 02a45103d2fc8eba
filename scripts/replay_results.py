"""Replay committed results: every ``best.json`` re-measured on its own final episodes.

    python scripts/replay_results.py                 # every results/*/*/best.json
    python scripts/replay_results.py results/mountaincar_lineargp results/cartpole_gpdqn/seed0

A run re-measures its recommended individual on ``final_eval_episodes`` fresh episodes whose
lanes are seeded from ``RunContext.final_seed()`` (``(2 * seed + 1) * SEED_CALLS``), and writes
their mean and std into ``best.json``. This script takes the run's seed, environment and
``final_eval_episodes`` from the ``.hydra/config.yaml`` beside each ``best.json``, rebuilds the
policy from the saved entry and measures it with ``scripts/evaluate.py``'s own functions
(``policy_from_entry``, parsed, never evaluated; ``measure``, the same lanes and seeds), and
checks that ``return_mean``, ``return_std`` and ``episodes`` come out exactly as saved.

Prints one line per file and a summary; exit status 0 when every file replays, 1 when one does
not, 2 (one ``error:`` line) for bad input (no best.json found, no config beside one).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _load_evaluate():
    spec = importlib.util.spec_from_file_location("evaluate_script", ROOT / "scripts" /
                                                  "evaluate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # (dataclasses look their module up there)
    spec.loader.exec_module(module)
    return module


evaluate = _load_evaluate()

import numpy as np  # noqa: E402
import torch  # noqa: E402

from gp_torchrl.rl.env_config import SEED_CALLS  # noqa: E402
from gp_torchrl.rl.spaces import SpaceError, resolve_env_id  # noqa: E402
from gp_torchrl.run.reporting import run_record  # noqa: E402


class InputError(Exception):
    """Bad input: one ``error:`` line, exit status 2."""


def find_best_files(paths: list[Path]) -> list[Path]:
    """``best.json`` files: the given files, and every ``*/best.json`` / ``*/*/best.json`` of the
    given folders (a results folder, one ``<env>_<algo>`` folder or one run folder)."""
    found = []
    for path in paths:
        if path.is_file():
            found.append(path)
        elif path.is_dir():
            found += sorted({*path.glob("best.json"), *path.glob("*/best.json"),
                             *path.glob("*/*/best.json")})
        else:
            raise InputError(f"{path}: no such file or folder")
    if not found:
        raise InputError(f"no best.json under {', '.join(str(p) for p in paths)}")
    return found


def recorded_run(best: Path) -> dict:
    """What the final measurement of the run that wrote ``best`` used."""
    config = best.parent / ".hydra" / "config.yaml"
    if not config.is_file():
        raise InputError(f"{best}: no {config.relative_to(best.parent)} beside it (the run's "
                         f"seed and final_eval_episodes)")
    try:  # YAML data, checked (run/reporting.run_record); the id never imported
        record = run_record(best.parent)
        env_id = resolve_env_id(record["env_id"], from_file=True)
    except (ValueError, SpaceError) as error:
        raise InputError(f"{best}: {error}") from None
    if record["final_eval_episodes"] < 1:
        raise InputError(f"{best}: its run measured it on no final episodes "
                         f"(final_eval_episodes: 0 in {config})")
    return {"seed": (2 * record["seed"] + 1) * SEED_CALLS, "env_id": env_id,
            "max_episode_steps": record["max_episode_steps"],
            "episodes": record["final_eval_episodes"]}


def replay(best: Path) -> tuple[bool, str]:
    """(whether ``best`` replays to its saved figures, a one-line report)."""
    entries = evaluate.load_entries(best)
    if len(entries) != 1:
        raise InputError(f"{best}: expected one entry, got {len(entries)}")
    entry, run = entries[0], recorded_run(best)
    if entry.get("env") != run["env_id"]:
        raise InputError(f"{best}: env {entry.get('env')!r}, its run's config {run['env_id']!r}")
    try:
        actor = evaluate.policy_from_entry(entry, run["env_id"])
    except ValueError as error:
        raise InputError(f"{best}: {error}") from None
    returns = evaluate.measure(actor, run["env_id"], run["max_episode_steps"], run["episodes"],
                               run["seed"]).tolist()
    # as experiment.py computes them: numpy over the returns as Python floats
    got = (float(np.mean(returns)), float(np.std(returns)), len(returns))
    saved = (entry.get("return_mean"), entry.get("return_std"), entry.get("episodes"))
    same = got == saved
    text = (f"{best}: {'ok' if same else 'MISMATCH'} {got[0]:.4f} +- {got[1]:.4f} over {got[2]} "
            f"episodes" + ("" if same else f" (saved {saved[0]} +- {saved[1]} over {saved[2]})"))
    return same, text


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    try:
        files = find_best_files([Path(a) for a in argv] or [ROOT / "results"])
        for best in files:  # every run's config read before any episode runs
            recorded_run(best)
        torch.set_num_threads(1)
        matched = 0
        for best in files:
            same, text = replay(best)
            matched += same
            print(text, flush=True)
    except (InputError, evaluate.InputError) as error:
        print(f"error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2
    print(f"{matched} of {len(files)} best.json replay to their saved return_mean, return_std "
          f"and episodes")
    return 0 if matched == len(files) else 1


if __name__ == "__main__":
    sys.exit(main())
