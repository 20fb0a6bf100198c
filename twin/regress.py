"""Headless regression runs: every closed-loop scenario over a few seeds, compared with the
committed baselines (tolerances below) and with the bars the paper's experiments set.

A metric is *worse* when it moved past its tolerance in its bad direction, *better* when it
moved past it in the good one; any *worse* metric or failed bar is a regression.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from controller.params import Params
from controller.scenarios import CLOSED_LOOP, get_scenario, paper_failures
from twin.scenarios import run_scenario

BASELINES = Path(__file__).resolve().parent / "baselines.json"
SEEDS = (0, 1, 2)

#: metric -> (tolerance, +1 if larger is worse / -1 if smaller is worse / 0 informational).
TOLERANCES: dict[str, tuple[float, int]] = {
    "caught_at": (3.0, +1),  # s
    "fell": (0.0, +1),  # False -> True is worse
    "hunting_amplitude": (0.02, +1),  # m
    "theta_pp": (0.02, +1),  # rad
    "theta_late_max": (0.01, +1),  # rad
    "max_abs_x": (0.05, +1),  # m
    "endstop_hits": (0.0, +1),  # count
    "mode_switches": (4.0, 0),  # count, informational
    "settle_time": (3.0, +1),  # s
}


def bars(scenario: str, m: dict) -> list[str]:
    """The paper-derived requirements this run fails (empty if it meets them all)."""
    return paper_failures(scenario, m)


def _job(args: tuple[str, Params, int]) -> dict:
    name, params, seed = args
    metrics, _ = run_scenario(name, get_scenario(name).base_params(params), seed)
    return metrics


def evaluate(
    params: Params,
    seeds: Iterable[int] = SEEDS,
    scenarios: Iterable[str] = CLOSED_LOOP,
    workers: int = 2,
) -> list[dict]:
    """Metrics of every scenario x seed, run on ``workers`` processes."""
    jobs = [(name, params, seed) for name in scenarios for seed in seeds]
    if workers <= 1:
        return [_job(j) for j in jobs]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(_job, jobs))


def _as_number(value) -> float:
    if value is None:
        return math.inf
    return float(value)


def compare_metric(name: str, now, base) -> str:
    """``same``, ``better``, ``worse`` or ``info`` for one metric against its baseline."""
    tol, direction = TOLERANCES[name]
    if direction == 0:
        return "info"
    a, b = _as_number(now), _as_number(base)
    if a == b:
        return "same"
    delta = (a - b) * direction
    if delta > tol:
        return "worse"
    if delta < -tol:
        return "better"
    return "same"


@dataclass(frozen=True)
class Row:
    """One line of the regression table."""

    scenario: str
    seed: int
    metric: str
    now: object
    base: object
    verdict: str


def compare(results: list[dict], baselines: dict) -> tuple[list[Row], list[str]]:
    """Table rows for every metric, and the list of regressions (worse metrics, failed bars)."""
    rows, regressions = [], []
    for m in results:
        key = f"{m['scenario']}/{m['seed']}"
        base = baselines.get(key)
        for problem in bars(m["scenario"], m):
            regressions.append(f"{key}: {problem}")
        if base is None:
            regressions.append(f"{key}: no baseline (run regress.py --update)")
            continue
        for name in TOLERANCES:
            verdict = compare_metric(name, m[name], base[name])
            rows.append(Row(m["scenario"], m["seed"], name, m[name], base[name], verdict))
            if verdict == "worse":
                regressions.append(
                    f"{key}: {name} {_fmt(m[name])} vs baseline "
                    f"{_fmt(base[name])} (tolerance {TOLERANCES[name][0]:g})"
                )
    return rows, regressions


def _fmt(value) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def load_baselines(path: Path = BASELINES) -> dict:
    """The committed baselines, keyed ``scenario/seed``."""
    if not path.exists():
        return {}
    return json.loads(path.read_text())


def save_baselines(results: list[dict], path: Path = BASELINES) -> None:
    """Write new baselines (only ``regress.py --update`` calls this)."""
    data = {f"{m['scenario']}/{m['seed']}": {k: m[k] for k in TOLERANCES} for m in results}
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
