"""Summarise run folders into the README's results table.

`python scripts/results_table.py results/` finds every run folder below the given ones (a folder
with best.json and stats.csv), groups them by (env, algo) and prints a Markdown table: mean +- std
over seeds of best.json's re-measured return and its complexity, episodes and frames used
(stats.csv's last row, plus best.json's final search, validation and pruning where they ran:
its `searched`, `validated` and `pruned` records) and wall time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

from gp_torchrl.run.reporting import Run, algo_label, read_stats


def run_folders(roots: list[Path]) -> list[Path]:
    found = set()
    for root in roots:
        for best in root.rglob("best.json"):
            if (best.parent / "stats.csv").exists():
                found.add(best.parent)
    return sorted(found)


def summarise(folder: Path) -> dict:
    best = json.loads((folder / "best.json").read_text())
    # stats.csv's last row plus what ran after it (validation, pruning) and a distill run's
    # teacher's time: the report's own totals (gp_torchrl.run.reporting.Run.totals)
    algo = algo_label(best["algo"], best)  # (+injection: tabled apart)
    run = Run(folder, best["env"], best["env"], algo, None,
              read_stats(folder / "stats.csv"), best=best)
    totals = run.totals
    teacher = best.get("teacher") or {}
    return {
        "env": best["env"],
        "algo": algo,
        "return": float(best["return_mean"]),
        "complexity": int(best["complexity"]),
        "final_episodes": int(best["episodes"]),
        "episodes": int(totals["episodes"]),
        "frames": int(totals["frames"]),
        "wall_s": float(totals["wall_s"]),
        "teacher_return": teacher.get("return_mean"),
        "teacher_frames": teacher.get("frames", 0) + sum(  # (every attempt's: teacher.attempts)
            r.get("frames", 0) for r in teacher.get("failed_attempts") or []),
        "formula": best.get("formula"),
        "folder": folder,
    }


def mean_std(values: list[float], digits: int = 1) -> str:
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{statistics.mean(values):.{digits}f} +- {statistics.stdev(values):.{digits}f}"


def teacher_column(group: list[dict]) -> str:
    """The teachers' return (distill), with their share of the frames; '-' for the others."""
    returns = [r["teacher_return"] for r in group if r["teacher_return"] is not None]
    if not returns:
        return "-"
    frames = [r["teacher_frames"] for r in group]
    return f"{mean_std(returns)} ({mean_std(frames, 0)} frames)"


def table(runs: list[dict]) -> str:
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for run in runs:
        groups[run["env"], run["algo"]].append(run)
    lines = [
        "| env | algo | seeds | return (best.json) | complexity | teacher return | episodes "
        "| frames (teacher + student) | wall time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (env, algo), group in sorted(groups.items()):
        lines.append(
            f"| {env} | {algo} | {len(group)} "
            f"| {mean_std([r['return'] for r in group])} "
            f"| {mean_std([r['complexity'] for r in group])} "
            f"| {teacher_column(group)} "
            f"| {mean_std([r['episodes'] for r in group], 0)} "
            f"| {mean_std([r['frames'] for r in group], 0)} "
            f"| {mean_std([r['wall_s'] / 60 for r in group])} min |"
        )
    lines += ["", "Per seed:", "", "| env | algo | run | return | complexity | formula |",
              "|---|---|---|---|---|---|"]
    for run in runs:
        formula = "; ".join(run["formula"] or [])
        lines.append(
            f"| {run['env']} | {run['algo']} | {run['folder'].name} | {run['return']:.1f} "
            f"| {run['complexity']} | `{formula}` |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    args = parser.parse_args(argv)
    runs = [summarise(f) for f in run_folders(args.folders)]
    if not runs:
        print(f"no run folders (best.json + stats.csv) under {args.folders}", file=sys.stderr)
        return 1
    print(table(runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
