"""Reports over run folders: learning curves, Pareto fronts, a results table, the formulas.

``write_report(root, out)`` (what ``scripts/report.py`` calls) finds every run folder below
``root`` (a folder with ``stats.csv`` and ``.hydra/config.yaml``), groups the runs by (env, algo)
and writes into ``out``: per environment ``<env>_learning_curves.png`` (best return against
cumulative env episodes, mean over seeds and a band) and ``<env>_pareto.png`` (return against
complexity of every ``pareto.json`` entry, ``best.json`` highlighted), and ``report.md``.

The aggregation of the learning curves is done by pure functions on arrays
(:func:`episode_grid`, :func:`step_values`, :func:`aggregate_curves`). ``best_return`` is a
best-so-far value logged once per generation at a cumulative episode count, so each seed's curve
is a step function: its value at x is its last logged value at or before x. Seeds are aligned on
the union of their logged episode counts; at each x only the seeds that have reached x count:
a seed's curve is never extended past its last logged point (nor before its first), so the mean
ends where the longest seed ends, and the band exists only where at least two seeds do.
"""

from __future__ import annotations

import csv
import functools
import json
import math
import re
import statistics
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless; before pyplot is imported

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from sympy.printing.latex import LatexPrinter  # noqa: E402

from gp_torchrl.run.files import UnsafePath, output_problem, read_bytes  # noqa: E402

__all__ = [
    "BANDS",
    "Curve",
    "Run",
    "aggregate_curves",
    "episode_grid",
    "find_runs",
    "formula_latex",
    "group_runs",
    "load_run",
    "plot_learning_curves",
    "plot_pareto",
    "results_table",
    "run_record",
    "step_values",
    "write_report",
]

BANDS = ("std", "minmax")
"""Spread bands: ``std`` = mean +- one (sample, ddof=1) standard deviation over seeds;
``minmax`` = the lowest to the highest seed."""


# --- aggregation (pure) --------------------------------------------------------------------------
def _curve_arrays(xs: Sequence[float], ys: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(xs, dtype=float)
    y = np.asarray(ys, dtype=float)
    if x.ndim != 1 or x.shape != y.shape:
        raise ValueError(f"a curve needs 1-d xs and ys of one length, got {x.shape} and {y.shape}")
    if x.size and np.any(np.diff(x) < 0):
        raise ValueError("a curve's xs (cumulative episodes) must be non-decreasing")
    return x, y


def step_values(xs: Sequence[float], ys: Sequence[float], grid: Sequence[float]) -> np.ndarray:
    """The step function through ``(xs, ys)`` sampled at ``grid``.

    At ``g`` the value is ``ys[i]`` for the last ``i`` with ``xs[i] <= g`` (where several points
    share one x, the last one); NaN where ``g < xs[0]`` (not logged yet) or ``g > xs[-1]`` (past
    the curve's end: never extrapolated). ``xs`` must be non-decreasing.
    """
    x, y = _curve_arrays(xs, ys)
    g = np.asarray(grid, dtype=float)
    out = np.full(g.shape, np.nan)
    if x.size == 0:
        return out
    index = np.searchsorted(x, g, side="right") - 1
    inside = (index >= 0) & (g <= x[-1])
    out[inside] = y[index[inside]]
    return out


def episode_grid(curves: Iterable[tuple[Sequence[float], Sequence[float]]]) -> np.ndarray:
    """The sorted union of the x values of all curves: where any seed's step function changes,
    so the aggregate of step functions is exact on it."""
    values = [np.asarray(xs, dtype=float) for xs, _ in curves]
    if not values:
        return np.zeros(0)
    return np.unique(np.concatenate(values))


@dataclass
class Curve:
    """Seeds aggregated on a grid: at ``grid[j]``, ``count[j]`` seeds have reached it; ``mean``
    is their mean; ``low``/``high`` the band (NaN where fewer than 2 seeds)."""

    grid: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    count: np.ndarray
    band: str


def aggregate_curves(
    curves: Sequence[tuple[Sequence[float], Sequence[float]]],
    band: str = "std",
    grid: Sequence[float] | None = None,
) -> Curve:
    """Mean and spread band of per-seed step curves ``[(episodes, best_return), ...]``.

    ``grid`` defaults to :func:`episode_grid` of the curves. At each grid point only the seeds
    whose curve covers it (first x <= point <= last x) count; mean is NaN where none does, the
    band (see :data:`BANDS`) is NaN where fewer than two do.
    """
    if band not in BANDS:
        raise ValueError(f"unknown band {band!r}; known: {BANDS}")
    grid = episode_grid(curves) if grid is None else np.asarray(grid, dtype=float)
    if not curves:
        empty = np.full(grid.shape, np.nan)
        return Curve(grid, empty, empty.copy(), empty.copy(), np.zeros(grid.shape, int), band)
    table = np.stack([step_values(xs, ys, grid) for xs, ys in curves])  # [seeds, grid]
    present = ~np.isnan(table)
    count = present.sum(axis=0)
    mean = np.full(grid.shape, np.nan)
    low = np.full(grid.shape, np.nan)
    high = np.full(grid.shape, np.nan)
    for j in np.flatnonzero(count):
        values = table[present[:, j], j]
        mean[j] = values.mean()
        if values.size >= 2:
            if band == "std":
                spread = values.std(ddof=1)
                low[j], high[j] = mean[j] - spread, mean[j] + spread
            else:
                low[j], high[j] = values.min(), values.max()
    return Curve(grid, mean, low, high, count, band)


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """(mean, sample std) of ``values``; std is NaN for fewer than 2 values, both for none."""
    values = [float(v) for v in values]
    if not values:
        return math.nan, math.nan
    if len(values) == 1:
        return values[0], math.nan
    return statistics.mean(values), statistics.stdev(values)


# --- run folders ---------------------------------------------------------------------------------
@dataclass
class Run:
    """One run folder: its config's env/algo/seed, its stats.csv columns and its JSON outputs."""

    folder: Path
    env_id: str
    env_name: str
    algo: str
    seed: int | None
    stats: dict[str, list[float]]
    pareto: list[dict] = field(default_factory=list)
    best: dict | None = None
    overrides: list[str] = field(default_factory=list)

    @property
    def last(self) -> dict[str, float]:
        """The last stats.csv row (empty if none)."""
        return {k: v[-1] for k, v in self.stats.items() if v}

    @property
    def totals(self) -> dict[str, float]:
        """The last stats.csv row with best.json's final search, validation and pruning added
        (their ``searched``, ``validated`` and ``pruned`` records' episodes, frames and wall_s:
        spent after that row), and a distill run's teacher's wall_s, its failed attempts'
        included (their frames are in stats.csv already)."""
        totals = self.last
        for record in ("searched", "validated", "pruned"):
            after = (self.best or {}).get(record) or {}
            for key in ("episodes", "frames", "wall_s"):
                if key in totals and _finite(after.get(key)):
                    totals[key] += after[key]
        teacher = (self.best or {}).get("teacher") or {}
        failed = teacher.get("failed_attempts")  # (teacher.attempts: trainings below target)
        for record in [teacher, *(failed if isinstance(failed, list) else [])]:
            if "wall_s" in totals and isinstance(record, dict) and _finite(record.get("wall_s")):
                totals["wall_s"] += record["wall_s"]
        return totals


def find_runs(root: str | Path) -> list[Path]:
    """Every folder at or below ``root`` holding ``stats.csv`` and ``.hydra/config.yaml``."""
    root = Path(root)
    found = {
        p.parent for p in root.rglob("stats.csv") if (p.parent / ".hydra/config.yaml").is_file()
    }
    return sorted(found)


def _number(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def read_stats(path: Path) -> dict[str, list[float]]:
    """stats.csv as ``{column: [float per generation]}`` (unparsable cells: NaN); ValueError
    (one line) for a file that is not CSV text."""
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            columns: dict[str, list[float]] = {name: [] for name in reader.fieldnames or []}
            for row in reader:
                for name in columns:
                    columns[name].append(_number(row.get(name)))
    except (UnicodeDecodeError, csv.Error) as error:
        raise ValueError(f"{path}: not a stats file ({type(error).__name__})") from None
    return columns


def _read_json(path: Path) -> Any:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError):
        return None


MAX_RECORD_BYTES = 1 << 20  # a larger .hydra file is refused before it is read


def _yaml_file(path: Path) -> Any:
    """A YAML file of a run's record as plain data (``yaml.safe_load``: no tag constructs an
    object), or ValueError (one line): unreadable, not UTF-8, malformed, a tag, too deep."""
    import yaml

    try:
        text = read_bytes(path, limit=MAX_RECORD_BYTES).decode("utf-8")
        return yaml.safe_load(text)
    except UnsafePath as error:
        raise ValueError(str(error)) from None
    except OSError as error:
        raise ValueError(f"{path}: cannot read ({error.strerror})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not UTF-8 text") from None
    except yaml.YAMLError as error:
        raise ValueError(f"{path}: malformed YAML ({' '.join(str(error).split())[:160]})"
                         ) from None
    except RecursionError:
        raise ValueError(f"{path}: nested too deeply") from None


def _field(cfg: dict, dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        node = node.get(part) if isinstance(node, dict) else None
    return node


def _int_field(value: Any, low: int, high: int | None = None) -> bool:
    return (isinstance(value, int) and not isinstance(value, bool) and value >= low
            and (high is None or value < high))


def run_record(folder: str | Path) -> dict:
    """What a run folder's ``.hydra/config.yaml`` records, read as data and checked (the one
    reader of ``scripts/report.py`` and ``scripts/replay_results.py``): ``env_id`` (a non-empty
    string; never imported here, see ``rl/spaces.resolve_env_id``), ``env_name``, ``algo``,
    ``seed`` (an integer in [0, 2**63)), ``final_eval_episodes`` (an integer >= 0),
    ``max_episode_steps`` (an integer >= 1 or null). ValueError (one line, naming the file and
    the field) for anything else: bad YAML, a ``!!python`` tag, ``seed: abc``, a missing key."""
    path = Path(folder) / ".hydra" / "config.yaml"
    cfg = _yaml_file(path)
    if not isinstance(cfg, dict):
        raise ValueError(f"{path}: not a config (a YAML mapping)")
    record = {"env_id": _field(cfg, "env.id"), "env_name": _field(cfg, "env.name"),
              "algo": _field(cfg, "algo.name"), "seed": _field(cfg, "seed"),
              "final_eval_episodes": _field(cfg, "final_eval_episodes"),
              "max_episode_steps": _field(cfg, "env.max_episode_steps")}
    checks = (
        ("env.id", isinstance(record["env_id"], str) and record["env_id"].strip() != ""),
        ("env.name", record["env_name"] is None or isinstance(record["env_name"], str)),
        ("algo.name", isinstance(record["algo"], str) and record["algo"] != ""),
        ("seed", _int_field(record["seed"], 0, 2**63)),
        ("final_eval_episodes", _int_field(record["final_eval_episodes"], 0)),
        ("env.max_episode_steps", record["max_episode_steps"] is None
         or _int_field(record["max_episode_steps"], 1)),
    )
    for name, ok in checks:
        if not ok:
            value = repr(_field(cfg, name))
            raise ValueError(f"{path}: {name} is {value[:60]}, not a value a run records")
    return record


def algo_label(algo: str, best: dict | None) -> str:
    """The name a run's algorithm is tabled and plotted under: ``algo``, with ``+injection``
    where its best.json records actor injection (``algo.injection.every > 0``)."""
    return f"{algo}+injection" if isinstance(best, dict) and isinstance(
        best.get("injection"), dict) else algo


def load_run(folder: str | Path) -> Run:
    """Read a run folder. Env id/name, algo and seed come from ``.hydra/config.yaml``
    (:func:`run_record`: a malformed one is a one-line ValueError)."""
    folder = Path(folder)
    record = run_record(folder)
    env_id = record["env_id"]
    env_name = record["env_name"] or env_id
    algo = record["algo"]
    seed = record["seed"]
    overrides_file = folder / ".hydra" / "overrides.yaml"
    overrides = []
    if overrides_file.is_file():
        loaded = _yaml_file(overrides_file)
        overrides = [str(o) for o in loaded] if isinstance(loaded, list) else []
    pareto = _read_json(folder / "pareto.json")
    best = _read_json(folder / "best.json")
    return Run(
        folder=folder,
        env_id=env_id,
        env_name=env_name,
        algo=algo_label(algo, best if isinstance(best, dict) else None),
        seed=int(seed) if isinstance(seed, int) else None,
        stats=read_stats(folder / "stats.csv"),
        pareto=[e for e in pareto if isinstance(e, dict)] if isinstance(pareto, list) else [],
        best=best if isinstance(best, dict) else None,
        overrides=overrides,
    )


def group_runs(runs: Iterable[Run]) -> dict[tuple[str, str], list[Run]]:
    """Runs by (env id, algo), each group sorted by seed then folder."""
    groups: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for run in runs:
        groups[run.env_id, run.algo].append(run)
    return {
        key: sorted(group, key=lambda r: (r.seed is None, r.seed or 0, str(r.folder)))
        for key, group in sorted(groups.items())
    }


def varying_overrides(group: Sequence[Run]) -> dict[str, set[str]]:
    """Override keys (other than seed) whose values differ between the runs of a group: such a
    group pools differently configured runs."""
    values: dict[str, set[str]] = defaultdict(set)
    keys_per_run = []
    for run in group:
        pairs = dict(o.split("=", 1) for o in run.overrides if "=" in o)
        pairs.pop("seed", None)
        keys_per_run.append(pairs)
    all_keys = set().union(*keys_per_run) if keys_per_run else set()
    for pairs in keys_per_run:
        for key in all_keys:
            values[key].add(pairs.get(key, "(default)"))
    return {k: v for k, v in sorted(values.items()) if len(v) > 1}


# --- figures -------------------------------------------------------------------------------------
def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "env"


def _colors(algos: Sequence[str]) -> dict[str, Any]:
    cmap = plt.get_cmap("tab10")
    return {algo: cmap(i % 10) for i, algo in enumerate(sorted(algos))}


BAND_LABEL = {"std": "mean ± 1 std over seeds", "minmax": "mean, band: min–max over seeds"}


def _legend_outside(ax) -> None:
    """The legend right of the axes: with four algorithms one inside them hides curves."""
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)


def plot_learning_curves(
    groups: dict[str, Sequence[Run]], env_id: str, path: Path, band: str = "std",
    x: str = "episodes",
) -> Path:
    """One env's figure: per algorithm, the mean over seeds of ``best_return`` against
    cumulative ``x`` (``episodes`` or ``frames``: env steps, a distill run's teacher's first;
    step-aligned, see :func:`aggregate_curves`) and the spread band."""
    colors = _colors(list(groups))
    fig, ax = plt.subplots(figsize=(9.5, 4.2), dpi=110)
    for algo, runs in sorted(groups.items()):
        curves = [(r.stats.get(x, []), r.stats.get("best_return", [])) for r in runs]
        curves = [(x, y) for x, y in curves if len(x)]
        if not curves:
            continue
        agg = aggregate_curves(curves, band=band)
        color = colors[algo]
        # solid where every seed counts; dotted where some have ended (runs of a frame budget
        # end at different episode counts, and the mean of the others jumps)
        every = agg.count == len(curves)
        some = ~every
        some[:-1] |= some[1:]  # (from the last point of the solid part on, so the two join)
        ax.plot(agg.grid, np.where(every, agg.mean, np.nan), drawstyle="steps-post",
                color=color, lw=2,
                label=f"{algo} (mean of {len(curves)} seed{'s' if len(curves) != 1 else ''})")
        if len(curves) > 1 and some.any():
            ax.plot(agg.grid, np.where(some, agg.mean, np.nan), drawstyle="steps-post",
                    color=color, lw=1.2, ls=":", label=f"{algo} (mean of the seeds not ended)")
        for xs, ys in curves:
            ax.plot(xs, ys, drawstyle="steps-post", color=color, lw=0.6, alpha=0.35)
        if np.any(~np.isnan(agg.low)):
            band_label = "± 1 std" if band == "std" else "min–max"
            ax.fill_between(agg.grid, agg.low, agg.high, step="post", color=color, alpha=0.2,
                            lw=0, label=f"{algo} {band_label} (where ≥ 2 seeds)")
    ax.set_xlabel(f"environment {x} (cumulative, training + assessment"
                  f"{', teachers included' if x == 'frames' else ''})")
    ax.set_ylabel("best return in the population")
    ax.set_title(f"{env_id}: learning curves ({BAND_LABEL[band]})", fontsize=10)
    ax.grid(alpha=0.3)
    _legend_outside(ax)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_pareto(groups: dict[str, Sequence[Run]], env_id: str, path: Path) -> Path:
    """One env's figure: return_mean against complexity of every pareto.json entry of every run,
    colored by algorithm (a faint line joins each run's front); best.json points as stars."""
    colors = _colors(list(groups))
    fig, ax = plt.subplots(figsize=(9.5, 4.2), dpi=110)
    for algo, runs in sorted(groups.items()):
        color = colors[algo]
        first = True
        for run in runs:
            points = sorted(
                (float(e["complexity"]), float(e["return_mean"]))
                for e in run.pareto
                if _finite(e.get("complexity")) and _finite(e.get("return_mean"))
            )
            if not points:
                continue
            xs, ys = zip(*points, strict=True)
            ax.plot(xs, ys, color=color, alpha=0.25, lw=1, drawstyle="steps-post")
            ax.scatter(xs, ys, color=color, s=18, alpha=0.7,
                       label=f"{algo}: pareto.json entries" if first else None)
            first = False
        best = [r.best for r in runs if r.best is not None]
        best = [b for b in best if _finite(b.get("complexity")) and _finite(b.get("return_mean"))]
        if best:
            ax.scatter([float(b["complexity"]) for b in best],
                       [float(b["return_mean"]) for b in best],
                       marker="*", s=180, color=color, edgecolors="black", linewidths=0.8,
                       zorder=5, label=f"{algo}: best.json (re-measured)")
    ax.set_xlabel("complexity (sum of node complexities)")
    ax.set_ylabel("mean return")
    ax.set_title(f"{env_id}: final Pareto fronts, one line per seed", fontsize=10)
    ax.grid(alpha=0.3)
    _legend_outside(ax)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@functools.cache
def _probe_env(env_id: str) -> tuple[int, int]:
    from gp_torchrl.rl.env_config import probe_env

    return probe_env(env_id, from_file=True)  # (an id from .hydra/config.yaml: never imported)


# --- formulas ------------------------------------------------------------------------------------
class _RoundedLatexPrinter(LatexPrinter):
    """sympy's LaTeX printer with floats rounded to ``digits`` significant digits."""

    def __init__(self, digits: int = 4):
        super().__init__()
        self.digits = digits

    def _print_Float(self, expr) -> str:
        text = f"{float(expr):.{self.digits}g}"
        if "e" in text:
            mantissa, exponent = text.split("e")
            return rf"{mantissa} \cdot 10^{{{int(exponent)}}}"
        return text


def formula_latex(entry: dict, env_id: str, digits: int = 4) -> list[str]:
    """LaTeX of each tree of a stored entry, rebuilt from its parsed trees (never ``sympify``,
    which evaluates text): the trees are parsed safely and turned into sympy by
    :func:`gp_torchrl.trees.export.to_sympy`. Raises ValueError if the entry does not parse."""
    from gp_torchrl.rl.policies import individual_from_entry, max_input_index
    from gp_torchrl.trees.export import to_sympy

    printer = _RoundedLatexPrinter(digits)
    texts = entry.get("trees")
    if texts is None and "program" in entry:
        # Linear GP (gp_torchrl.linear, not in the tests yet): its own safe parser and sympy
        from gp_torchrl.linear import program_from_dict
        from gp_torchrl.linear import to_sympy as program_sympy

        return [_latex(printer, expr) for expr in program_sympy(program_from_dict(entry))]
    if not isinstance(texts, list):
        raise ValueError("the entry has neither 'trees' nor a 'program'")
    try:
        n_inputs, n_actions = _probe_env(env_id)
    except ValueError:  # an env not installed here: infer the sizes from the entry
        n_inputs, n_actions = max_input_index(texts) + 1 or 1, len(texts)
    individual, _ = individual_from_entry(entry, n_inputs, n_actions, env_id=env_id)
    return [_latex(printer, expr) for expr in to_sympy(individual)]


def _latex(printer: LatexPrinter, expr) -> str:
    try:
        return printer.doprint(expr)
    except RecursionError:
        return r"\text{(too deep to print)}"


# --- report --------------------------------------------------------------------------------------
def _fmt(values: Sequence[float], digits: int = 1) -> str:
    values = [v for v in values if _finite(v)]
    mean, std = mean_std(values)
    if not values:
        return "n/a"
    if math.isnan(std):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _fmt_time(seconds: Sequence[float]) -> str:
    seconds = [s for s in seconds if _finite(s)]
    if not seconds:
        return "n/a"
    mean = statistics.mean(seconds)
    return f"{mean / 60:.1f} min" if mean >= 60 else f"{mean:.1f} s"


def results_table(groups: dict[tuple[str, str], Sequence[Run]]) -> str:
    """Markdown table, one row per (env, algo): seeds; best.json return and complexity, mean ±
    sample std over seeds; episodes used (stats.csv's last row, plus a final pruning's) and
    wall time, means."""
    lines = [
        "| env | algo | seeds | return (best.json) | complexity (best.json) "
        "| episodes used | wall time |",
        "|---|---|---|---|---|---|---|",
    ]
    for (env_id, algo), runs in groups.items():
        best = [r.best for r in runs if r.best is not None]
        episodes = [r.totals.get("episodes", math.nan) for r in runs]
        episodes = [e for e in episodes if _finite(e)]
        episodes_text = f"{statistics.mean(episodes):.0f}" if episodes else "n/a"
        lines.append(
            f"| {env_id} | {algo} | {len(runs)} "
            f"| {_fmt([b.get('return_mean') for b in best])} "
            f"| {_fmt([b.get('complexity') for b in best])} "
            f"| {episodes_text} "
            f"| {_fmt_time([r.totals.get('wall_s', math.nan) for r in runs])} |"
        )
    return "\n".join(lines)


def _formula_section(run: Run, root: Path) -> list[str]:
    try:
        where = run.folder.relative_to(root)
    except ValueError:
        where = run.folder
    title = f"- **{where}** (seed {run.seed})"
    if run.best is None:
        return [title + ": no best.json (unfinished run?)"]
    best = run.best
    head = (f"{title}: return {_fmt([best.get('return_mean')], 2)} "
            f"± {_fmt([best.get('return_std')], 2)} over {best.get('episodes', '?')} episodes, "
            f"complexity {best.get('complexity', '?')}")
    lines = [head]
    formulas = best.get("formula") if isinstance(best.get("formula"), list) else []
    try:
        latex = formula_latex(best, run.env_id)
    except (ValueError, RecursionError) as error:
        latex = []
        lines.append(f"  - LaTeX: n/a ({' '.join(str(error).split())})")
    for i in range(max(len(formulas), len(latex))):
        plain = formulas[i] if i < len(formulas) else "?"
        lines.append(f"  - output {i}: `{plain}`")
        if i < len(latex):
            lines.append(f"\n    $$y_{{{i}}} = {latex[i]}$$\n")
    return lines


def write_report(root: str | Path, out: str | Path | None = None, band: str = "std") -> Path:
    """Figures and ``report.md`` for every run folder below ``root``, written into ``out``
    (default ``root/report``). Returns the path of report.md; ValueError if no run is found."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root} is not a folder")
    out = Path(out) if out is not None else root / "report"
    problem = output_problem(out, folder=True)
    if problem is not None:  # (checked before any figure is drawn)
        raise ValueError(f"--out: {problem}")
    folders = [f for f in find_runs(root) if out not in f.parents]
    if not folders:
        raise ValueError(f"no run folders (stats.csv and .hydra/config.yaml) below {root}")
    runs = [load_run(f) for f in folders]
    groups = group_runs(runs)
    out.mkdir(parents=True, exist_ok=True)
    by_env: dict[str, dict[str, list[Run]]] = defaultdict(dict)
    for (env_id, algo), group in groups.items():
        by_env[env_id][algo] = list(group)

    lines = [
        f"# Report: {root}",
        "",
        f"{len(runs)} run{'s' if len(runs) != 1 else ''} in {len(groups)} group"
        f"{'s' if len(groups) != 1 else ''} (env × algo).",
        "",
        "## Results",
        "",
        results_table(groups),
        "",
        "Return and complexity: best.json (the recommended individual, re-measured on fresh "
        "episodes), mean ± sample std over seeds. Episodes used: cumulative env episodes "
        "(training and assessment) at the last generation of stats.csv, plus best.json's final "
        "pruning if any, mean over seeds. Wall time: stats.csv's last wall_s (plus the "
        "validation's and pruning's, and a distill run's teacher's), mean over seeds.",
        "",
    ]
    for (env_id, algo), group in groups.items():
        pooled = varying_overrides(group)
        if pooled:
            detail = "; ".join(f"{k} in {sorted(v)}" for k, v in pooled.items())
            lines += [f"Note: {env_id} / {algo} pools runs with different overrides: {detail}.",
                      ""]
    for env_id, algos in by_env.items():
        slug = _slug(next(iter(algos.values()))[0].env_name)
        curve = plot_learning_curves(algos, env_id, out / f"{slug}_learning_curves.png", band)
        by_frames = plot_learning_curves(algos, env_id, out / f"{slug}_learning_frames.png",
                                         band, x="frames")
        front = plot_pareto(algos, env_id, out / f"{slug}_pareto.png")
        lines += [
            f"## {env_id}",
            "",
            f"![{env_id} learning curves]({curve.name})",
            "",
            f"![{env_id} learning curves over frames]({by_frames.name})",
            "",
            "The same against environment frames (a distill run's teacher's frames counted "
            "first, from 0): the sample efficiency of each algorithm.",
            "",
            f"Best return in the population against cumulative environment episodes; line: "
            f"mean over seeds (dotted where some seeds have ended), thin: each seed, shaded: "
            f"{BAND_LABEL[band].replace('mean, band: ', '')} (only where at least 2 seeds have "
            f"reached that many episodes; a seed's curve ends at its last logged generation).",
            "",
            f"![{env_id} Pareto fronts]({front.name})",
            "",
            "Every pareto.json entry of every run (return as assessed during the run) against "
            "its complexity; stars: best.json, re-measured on fresh episodes.",
            "",
        ]
        for algo, group in algos.items():
            lines += [f"### {env_id} / {algo}: best individuals", ""]
            for run in group:
                lines += _formula_section(run, root)
            lines.append("")
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return report
