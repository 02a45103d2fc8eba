"""Where a profiled run's time goes, by the files it is spent in: the standard library's
cProfile (no function of the code under test replaced), its per-function own times summed into
the parts of a table of path fragments (used by ``gpdqn``'s time split)."""

from __future__ import annotations


def _transparent(path: str, stdlib: str) -> bool:
    """Builtins, the standard library and numpy: their own time goes to their callers."""
    return path == "~" or path.startswith("<") or path.startswith(stdlib) or "/numpy/" in path


def _part_of(path: str, parts) -> str:
    return next(part for _g, part, fragments, _w in parts if any(f in path for f in fragments))


def profile_parts(stats: dict, parts, step_function: tuple[str, str]
                  ) -> tuple[dict[str, float], dict[str, int], int]:
    """{part: own seconds}, {part: Python calls}, calls of ``step_function`` (a (path suffix,
    function name)), from ``pstats.Stats(...).stats`` and a parts table of (group, part, path
    fragments, what) rows (the last part's fragments should match every path, e.g. ``("",)``).

    Each function's own time (cProfile's ``tottime``) goes to its part; a builtin's, a standard
    library or numpy function's goes to its callers in proportion to the time it spent called
    from each (cProfile's per-caller cumulative time), through chains of such functions.
    """
    import sysconfig

    stdlib = sysconfig.get_paths()["stdlib"].replace("\\", "/")
    shares: dict[tuple, dict[str, float]] = {}

    def share(key, seen=()) -> dict[str, float]:  # {part: fraction} of a function's own time
        if key in shares:
            return shares[key]
        path = key[0].replace("\\", "/")
        if not _transparent(path, stdlib):
            shares[key] = {_part_of(path, parts): 1.0}
            return shares[key]
        callers = {c: v[3] for c, v in stats[key][4].items() if c not in seen and c != key}
        total = sum(callers.values())
        if not callers or total <= 0:
            return {parts[-1][1]: 1.0}
        out: dict[str, float] = {}
        for caller, ct in callers.items():
            for part, f in share(caller, (*seen, key)).items():
                out[part] = out.get(part, 0.0) + f * ct / total
        if not seen:
            shares[key] = out
        return out

    seconds: dict[str, float] = {}
    calls: dict[str, int] = {}
    steps = 0
    for key, (_cc, nc, tt, _ct, _callers) in stats.items():
        path = key[0].replace("\\", "/")
        for part, f in share(key).items():
            seconds[part] = seconds.get(part, 0.0) + f * tt
        if not _transparent(path, stdlib):
            part = _part_of(path, parts)
            calls[part] = calls.get(part, 0) + nc
        if path.endswith(step_function[0]) and key[2] == step_function[1]:
            steps += nc
    return seconds, calls, steps


