"""Headless regression runs with statistics: did a change make control better or worse, and
how sure is that?

Every closed-loop scenario runs over ``SEEDS`` noise and disturbance seeds on the batch
(twin/studies/batch.py: one rollout for all seeds). Each metric's change is paired, seed by seed,
against the committed baselines (twin/studies/baselines.json, the same seeds run by the code and
parameters of the last ``--update``), and reported as the mean change with its 95 %
t-interval. A change is

- **worse** when the whole interval lies beyond the metric's practical threshold in its bad
  direction, **better** when it lies beyond it in the good one;
- **no change** when the whole interval lies within the threshold;
- **unclear** otherwise (more seeds, or a closer look, would tell).

The paper's bars (controller.scenarios.paper_failures) stay absolute checks of every run.
"""

from __future__ import annotations

import time

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from controller.params import Params
from controller.scenarios import CLOSED_LOOP, get_scenario, paper_failures
from twin.studies.batch import Case, run_batch

BASELINES = Path(__file__).resolve().parent / "baselines.json"
#: The same with the MCU's integer law closing the loop at its 1600 Hz (twin/mcu_loop.py).
BASELINES_MCU = Path(__file__).resolve().parent / "baselines_mcu.json"
#: 30 seeds: a paired 95 % interval of the hunting amplitude about +/-0.6 mm wide.
SEEDS = tuple(range(30))

#: metric -> (practical threshold, +1 if larger is worse / 0 informational). A mean change
#: within the threshold does not matter to a user: 2 mm of hunting is 3 % of the paper's
#: ~7-10 cm, 2 mrad of rod angle a tenth of its peak-to-peak, a tenth of a second of timing.
THRESHOLDS: dict[str, tuple[float, int]] = {
    "caught_at": (0.2, +1),  # s
    "fell": (0.05, +1),  # share of the runs
    "hunting_amplitude": (0.002, +1),  # m
    "theta_pp": (0.002, +1),  # rad
    "theta_late_max": (0.002, +1),  # rad
    "max_abs_x": (0.005, +1),  # m
    "endstop_hits": (0.1, +1),  # mean count a run
    "mode_switches": (1.0, 0),  # count, informational
    "settle_time": (0.2, +1),  # s
}
#: The verdicts, in the order the summary counts them.
VERDICTS = ("worse", "better", "no change", "unclear", "info")
#: Metrics that are None when the event never came (never caught, never settled): counted as
#: the run's whole duration, at least what they would have been.
CENSORED = ("caught_at", "settle_time")


def evaluate(
    params: Params,
    seeds: Iterable[int] = SEEDS,
    scenarios: Iterable[str] = CLOSED_LOOP,
    nthread: int = 2,
    loop: str = "pc",
    out: dict | None = None,
    progress=None,
) -> dict[str, dict[str, list]]:
    """Each scenario's metrics over ``seeds``: ``{scenario: {metric: [value a seed]}}`` (the
    twin with ``params``, its friction and controller included, one batch a scenario). With
    ``loop = "mcu"`` the MCU's integer law closes the loop instead, a run a seed at its tick
    (twin/mcu_loop.py; the same starts, seeds and disturbances). Each scenario's results go
    into ``out`` as it finishes (a caller interrupted by Ctrl-C keeps them), and
    ``progress(scenario, seconds)`` is called then."""
    seeds = list(seeds)
    out = {} if out is None else out
    if loop not in ("pc", "mcu"):
        raise ValueError(f"loop = {loop!r}; give 'pc' or 'mcu'")
    for name in scenarios:
        t0 = time.perf_counter()
        if loop == "mcu":
            from twin.mcu_loop import run_scenario

            runs = [run_scenario(name, params, seed) for seed in seeds]
            out[name] = {metric: [_plain(m[metric]) for m in runs] for metric in THRESHOLDS}
        else:
            cases = [Case(name, params.cart_friction, seed) for seed in seeds]
            m = run_batch(
                params, [params.dither_amplitude], [params.dither_width], cases, None, nthread
            )
            out[name] = {metric: [_plain(v) for v in m[metric][0]] for metric in THRESHOLDS}
        if progress is not None:
            progress(name, time.perf_counter() - t0)
    return out


def _plain(value):
    """A JSON value: None, bool, int or float."""
    if value is None or isinstance(value, bool | int | float):
        return value
    value = value.item()
    return None if isinstance(value, float) and math.isnan(value) else value


def _numbers(values: list, duration: float) -> np.ndarray:
    return np.array([duration if v is None else float(v) for v in values], float)


@dataclass(frozen=True)
class Change:
    """One metric of one scenario: the baseline and current means, the paired mean change
    with its 95 % interval (lo, hi), the threshold and the verdict."""

    scenario: str
    metric: str
    base: float
    now: float
    change: float
    lo: float
    hi: float
    threshold: float
    verdict: str
    per_seed: tuple[float, ...]


def paired(scenario: str, metric: str, now: list, base: list) -> Change:
    """The paired change of ``metric`` over the seeds (now minus base, seed by seed)."""
    duration = get_scenario(scenario).duration
    a, b = _numbers(now, duration), _numbers(base, duration)
    d = a - b
    n = len(d)
    mean = float(d.mean())
    half = float(stats.t.ppf(0.975, n - 1) * d.std(ddof=1) / math.sqrt(n)) if n > 1 else math.inf
    lo, hi = mean - half, mean + half
    threshold, direction = THRESHOLDS[metric]
    if direction == 0:
        verdict = "info"
    elif lo > threshold:
        verdict = "worse"
    elif hi < -threshold:
        verdict = "better"
    elif -threshold <= lo and hi <= threshold:
        verdict = "no change"
    else:
        verdict = "unclear"
    return Change(
        scenario, metric, float(b.mean()), float(a.mean()), mean, lo, hi, threshold, verdict,
        tuple(d.tolist()),
    )  # fmt: skip


def compare(
    results: dict, baselines: dict, seeds: Iterable[int] = SEEDS, bars: bool = True
) -> tuple[list[Change], list[str]]:
    """Every metric's paired change against ``baselines`` (``results`` over ``seeds``), and
    the regressions: worse metrics, and (with ``bars``) runs that fail the paper's bars. The
    bars describe the paper's 50 Hz loop on its rig; the MCU's loop is held to its own
    baselines only (it hunts less than the bars' 7 cm)."""
    seeds = list(seeds)
    if baselines and baselines.get("seeds") != seeds:
        raise ValueError(
            f"the baselines were run over seeds {baselines.get('seeds')}, this run over "
            f"{seeds}: pair like with like (regress.py --update writes new baselines)"
        )
    changes, regressions = [], []
    for scenario, metrics in results.items():
        for k, seed in enumerate(seeds):
            run = {m: metrics[m][k] for m in metrics}
            for problem in paper_failures(scenario, run) if bars else ():
                regressions.append(f"{scenario}, seed {seed}: {problem}")
        base = baselines.get("scenarios", {}).get(scenario)
        if base is None:
            regressions.append(f"{scenario}: no baseline (run regress.py --update)")
            continue
        for metric in THRESHOLDS:
            c = paired(scenario, metric, metrics[metric], base[metric])
            changes.append(c)
            if c.verdict == "worse":
                regressions.append(
                    f"{scenario}: {metric} worse by {c.change:+.4g} "
                    f"(95 % interval {c.lo:+.4g} .. {c.hi:+.4g}, threshold {c.threshold:g})"
                )
    return changes, regressions


def table(changes: list[Change]) -> str:
    """The printed table: one line a scenario and metric."""
    lines = [
        f"{'scenario':9s} {'metric':18s} {'baseline':>9s} {'now':>9s} {'change':>10s} "
        f"{'95 % interval':>22s} {'threshold':>9s}  verdict"
    ]
    for c in changes:
        lines.append(
            f"{c.scenario:9s} {c.metric:18s} {c.base:9.4g} {c.now:9.4g} {c.change:+10.3g} "
            f"{f'{c.lo:+.3g} .. {c.hi:+.3g}':>22s} {c.threshold:9g}  {c.verdict}"
        )
    return "\n".join(lines)


def summary(changes: list[Change], scenarios: int, seeds: int) -> str:
    """The line after the table: how many scenarios x seeds ran, and how many of the changes
    got each verdict (in :data:`VERDICTS` order)."""
    counts = {v: sum(c.verdict == v for c in changes) for v in VERDICTS}
    return f"{scenarios} scenarios x {seeds} seeds: " + ", ".join(
        f"{n} {v}" for v, n in counts.items()
    )


def plot(changes: list[Change], path: Path) -> Path:
    """Per-seed changes of every judged metric (dots), their mean and 95 % interval (bar), and
    the threshold band (grey), one panel a metric and a row a scenario; written to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    judged = [c for c in changes if c.verdict != "info"]
    scenarios = sorted({c.scenario for c in judged}, key=[c.scenario for c in judged].index)
    metrics = sorted({c.metric for c in judged}, key=[c.metric for c in judged].index)
    fig, axes = plt.subplots(
        len(scenarios), len(metrics), figsize=(2.1 * len(metrics), 1.9 * len(scenarios)),
        squeeze=False,
    )  # fmt: skip
    colours = {"worse": "tab:red", "better": "tab:green", "no change": "tab:blue"}
    for c in judged:
        ax = axes[scenarios.index(c.scenario)][metrics.index(c.metric)]
        ax.axhspan(-c.threshold, c.threshold, color="0.9")
        ax.axhline(0.0, color="0.6", lw=0.6)
        jitter = np.linspace(-0.25, 0.25, len(c.per_seed))
        ax.plot(jitter, c.per_seed, ".", ms=3, color="0.35")
        colour = colours.get(c.verdict, "tab:orange")
        ax.errorbar([0.6], [c.change], yerr=[[c.change - c.lo], [c.hi - c.change]], fmt="o",
                    color=colour, capsize=3)  # fmt: skip
        ax.set_xlim(-0.5, 0.9)
        ax.set_xticks([])
        ax.tick_params(labelsize=6)
        ax.set_title(f"{c.scenario}: {c.metric}\n{c.verdict}", fontsize=7, color=colour)
    fig.suptitle("change against the baselines, seed by seed (grey band: no practical change)",
                 fontsize=8)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def load_baselines(path: Path = BASELINES) -> dict:
    """The committed baselines: ``{"seeds": [...], "scenarios": {name: {metric: [...]}}}``."""
    if not path.exists():
        return {}
    return json.loads(path.read_text())


def save_baselines(results: dict, seeds: Iterable[int], path: Path = BASELINES) -> None:
    """Write new baselines (only ``regress.py --update`` calls this)."""
    data = {"seeds": list(seeds), "scenarios": results}
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
