"""Robust scoring of stiction-compensation candidates in the calibrated twin (issue #6).

Every candidate (amplitude V, width s^2/m^2) runs `hold` over seeds x friction levels and
`kick` over the friction levels, with sensor noise and latency on. A candidate that falls or
touches an end stop in any case is rejected. The objective is the worst-case hunting amplitude
over the hold cases (lower is better), ties broken by the mean.
"""

from __future__ import annotations

import textwrap

import csv
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.encoder import theta_radians, x_metres
from controller.params import Params
from controller.scenarios import get_scenario
from controller.loop import periods_in
from twin.studies.batch import Case, run_batch

#: The paper's eq. (13) setting (amplitude V, width s^2/m^2): the parameters' defaults.
PAPER = (Params().dither_amplitude, Params().dither_width)
OBJECTIVE = (
    "minimise the worst-case hold hunting_amplitude (half peak-to-peak of x over the "
    "last half of each hold run) over all friction levels and seeds; reject any "
    "candidate that falls or touches an end stop in any hold or kick case; ties by the "
    "mean hunting"
)


def scoring_params(params: Params) -> Params:
    """The run's parameters with sensor noise on (half a count, unless set) and latency kept."""
    changes = {}
    if params.x_noise == 0.0:
        changes["x_noise"] = x_metres(0.5, params)
    if params.theta_noise == 0.0:
        changes["theta_noise"] = theta_radians(0.5, params)
    return params.replace(**changes)


def make_cases(
    params: Params,
    spread: float = 0.3,
    levels: int = 4,
    seeds: int = 3,
    kick: bool = True,
    first_seed: int = 0,
) -> list[Case]:
    """Hold cases (levels x seeds) and kick cases (levels, one seed) around the calibrated
    friction (N), from (1 - spread) to (1 + spread) times it. The hold seeds are
    ``first_seed`` .. ``first_seed + seeds - 1``, the kick's ``first_seed``."""
    frictions = params.cart_friction * np.linspace(1 - spread, 1 + spread, levels)
    cases = [Case("hold", float(f), first_seed + s) for f in frictions for s in range(seeds)]
    if kick:
        cases += [Case("kick", float(f), first_seed) for f in frictions]
    return cases


def paper_in_grid(params: Params) -> bool:
    """Whether the paper's eq. (13) setting is scored as the grid's last candidate: with the
    paper's law (compensation dither). Otherwise it is scored in a batch of its own
    (:func:`score_paper`)."""
    return params.compensation == "dither"


def candidates(
    params: Params,
    amp_range: tuple[float, float],
    width_range: tuple[float, float],
    n_amp: int,
    n_width: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The grid's (amplitude V, width s^2/m^2) pairs (:func:`grid`), and after them, with
    the paper's law (:func:`paper_in_grid`), its eq. (13) setting :data:`PAPER`."""
    amps, widths = grid(amp_range, width_range, n_amp, n_width)
    if paper_in_grid(params):  # the paper's eq. (13) setting, scored alongside
        amps = np.append(amps, PAPER[0])
        widths = np.append(widths, PAPER[1])
    return amps, widths


def case_seconds(cases: Sequence[Case], hold_duration: float) -> dict[str, float]:
    """Each scenario's run length in ``cases``, s: ``hold_duration`` for hold, the
    scenario's own for the others; in the order the scenarios first appear."""
    return {
        name: hold_duration if name == "hold" else get_scenario(name).duration
        for name in dict.fromkeys(c.scenario for c in cases)
    }


def progress_total(
    params: Params, cases: Sequence[Case], hold_duration: float, trials: int = 0
) -> int:
    """The control periods a study's progress counts: one pass of ``cases`` (hold
    ``hold_duration`` s long) for the grid, one for each batch of 10 of the ``trials``
    optuna trials (:func:`optimise`), and one for the paper's own batch when it is not in the
    grid (:func:`paper_in_grid`)."""
    seconds = case_seconds(cases, hold_duration)
    periods = sum(periods_in(d, params) for d in seconds.values())
    return periods * (1 + -(-trials // 10) + (not paper_in_grid(params)))


def describe(params: Params, n_candidates: int, cases: Sequence[Case], hold_duration: float) -> str:
    """The line that opens a study: the compensation, the candidates x cases (hold
    ``hold_duration`` s, kick its scenario's s), the sensor noise (m, rad), the latency (ms)
    and the friction levels (N)."""
    hold_cases = sum(c.scenario == "hold" for c in cases)
    return (
        f"compensation: {params.compensation}; {n_candidates} candidates x {len(cases)} cases "
        f"({hold_cases} hold x {hold_duration:g} s, {len(cases) - hold_cases} kick x "
        f"{get_scenario('kick').duration:g} s); "
        f"x_noise {params.x_noise:.3g} m, theta_noise {params.theta_noise:.3g} rad, "
        f"latency {params.latency * 1e3:g} ms; frictions "
        f"{sorted({round(c.friction, 3) for c in cases})} N"
    )


@dataclass
class Scores:
    """Per-candidate summary and the per-case table."""

    amplitude: np.ndarray
    width: np.ndarray
    cases: list[Case]
    results: dict[str, dict[str, np.ndarray]]  # by scenario: metric -> (cand, case)
    case_index: dict[str, list[int]]

    def hold(self, metric: str) -> np.ndarray:
        """One metric of the hold cases, (candidates, cases)."""
        return self.results["hold"][metric]

    def __add__(self, other: Scores) -> Scores:
        """The candidates of both, over the same cases."""
        if other.cases != self.cases:
            raise ValueError("scores over different cases cannot be joined")
        results = {
            name: {m: np.concatenate([r[m], other.results[name][m]]) for m in r}
            for name, r in self.results.items()
        }
        return Scores(
            np.concatenate([self.amplitude, other.amplitude]),
            np.concatenate([self.width, other.width]),
            self.cases,
            results,
            self.case_index,
        )

    @property
    def worst_hunting(self) -> np.ndarray:
        return self.hold("hunting_amplitude").max(axis=1)

    @property
    def mean_hunting(self) -> np.ndarray:
        return self.hold("hunting_amplitude").mean(axis=1)

    @property
    def rejected(self) -> np.ndarray:
        bad = np.zeros(len(self.amplitude), bool)
        for r in self.results.values():
            bad |= (r["fell"] == True).any(axis=1) | (r["endstop_hits"] > 0).any(axis=1)  # noqa: E712
        return bad

    def best(self) -> int:
        """Index of the best admissible candidate (ValueError if none is)."""
        order = np.lexsort((self.mean_hunting, self.worst_hunting))
        for i in order:
            if not self.rejected[i]:
                return int(i)
        raise ValueError("every candidate fell or hit an end stop in some case")

    def summary(self, i: int) -> dict:
        """Worst and mean of each metric for candidate ``i``."""
        out = {
            "amplitude": float(self.amplitude[i]),
            "width": float(self.width[i]),
            "rejected": bool(self.rejected[i]),
        }
        for metric in ("hunting_amplitude", "theta_pp", "u_rms"):
            values = (
                np.concatenate([r[metric][i] for r in self.results.values()])
                if metric != "hunting_amplitude"
                else self.hold(metric)[i]
            )
            out[f"{metric}_worst"] = float(values.max())
            out[f"{metric}_mean"] = float(values.mean())
        out["falls"] = int(
            sum(
                (r["fell"][i] == True).sum()  # noqa: E712
                for r in self.results.values()
            )
        )
        out["endstop_hits"] = int(sum(r["endstop_hits"][i].sum() for r in self.results.values()))
        return out

    def write_csv(self, path: Path, compensation: str) -> None:
        """One row per candidate x case. Written whole or not at all (a temporary file,
        then renamed), so an interrupted write leaves no half a CSV."""
        path.parent.mkdir(parents=True, exist_ok=True)
        part = path.with_name(path.name + ".part")
        with part.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(
                [
                    "compensation",
                    "amplitude_V",
                    "width_s2_m2",
                    "scenario",
                    "friction_N",
                    "seed",
                    "hunting_amplitude_m",
                    "theta_pp_rad",
                    "u_rms_V",
                    "fell",
                    "endstop_hits",
                ]
            )
            for name, idx in self.case_index.items():
                r = self.results[name]
                for i in range(len(self.amplitude)):
                    for j, c in enumerate(idx):
                        case = self.cases[c]
                        w.writerow(
                            [
                                compensation,
                                self.amplitude[i],
                                self.width[i],
                                name,
                                f"{case.friction:.4f}",
                                case.seed,
                                f"{r['hunting_amplitude'][i, j]:.6f}",
                                f"{r['theta_pp'][i, j]:.6f}",
                                f"{r['u_rms'][i, j]:.4f}",
                                int(r["fell"][i, j] is True),
                                int(r["endstop_hits"][i, j]),
                            ]
                        )
        part.replace(path)


def score(
    params: Params,
    amplitude: Sequence[float],
    width: Sequence[float],
    cases: Sequence[Case],
    nthread: int = 2,
    progress: Callable[[int], None] | None = None,
    hold_duration: float | None = None,
    client=None,
    loop: str = "pc",
) -> Scores:
    """Run every candidate in every case and collect the scores; ``hold_duration`` (s)
    overrides the hold scenario's. Without ``client``: one batch here, ``progress`` per
    control period. With a Dask ``client`` (twin/studies/sweep.py): in chunks of candidates on its
    workers, ``progress`` as each chunk finishes. The scores are the same bits either way.
    ``loop = "mcu"``: the MCU's integer law closes the loop instead (twin/mcu_loop.py, a run
    a candidate and case at its tick)."""
    if loop not in ("pc", "mcu"):
        raise ValueError(f"loop = {loop!r}; give 'pc' or 'mcu'")
    if client is not None:
        return _score_in_chunks(
            client, params, amplitude, width, cases, nthread, progress, hold_duration, loop
        )
    if loop == "mcu":
        from twin.mcu_loop import run_cases
    results, index = {}, {}
    for name in dict.fromkeys(c.scenario for c in cases):
        idx = [k for k, c in enumerate(cases) if c.scenario == name]
        duration = hold_duration if name == "hold" else None
        study = [cases[k] for k in idx]
        results[name] = (
            run_cases(params, amplitude, width, study, duration, progress)
            if loop == "mcu"
            else run_batch(params, amplitude, width, study, duration, nthread, progress)
        )
        index[name] = idx
    return Scores(
        np.asarray(amplitude, float), np.asarray(width, float), list(cases), results, index
    )


def _score_in_chunks(
    client, params, amplitude, width, cases, nthread, progress, hold_duration, loop="pc"
):
    from twin.studies import sweep

    amplitude, width = np.asarray(amplitude, float), np.asarray(width, float)
    n = len(amplitude)
    pieces = [list(p) for p in sweep.chunked(range(n), sweep.chunk_size(n, client))]
    periods = sum(
        round((hold_duration if name == "hold" and hold_duration else d) * params.control_rate)
        for name, d in {c.scenario: get_scenario(c.scenario).duration for c in cases}.items()
    )
    job = functools.partial(
        _score_chunk, params, amplitude, width, list(cases), nthread, hold_duration, loop
    )
    done = None if progress is None else (lambda k, _: progress(periods * len(pieces[k]) / n))
    parts = sweep.run_chunks(client, job, pieces, done)
    return sum(parts[1:], parts[0])


def _score_chunk(params, amplitude, width, cases, nthread, hold_duration, loop, which) -> Scores:
    """One chunk of :func:`score` on a cluster: the candidates ``which``, on a worker."""
    return score(
        params, amplitude[which], width[which], cases, nthread, None, hold_duration, loop=loop
    )


def optimise(
    params: Params,
    cases: Sequence[Case],
    trials: int,
    seed: int,
    amp_range: tuple[float, float],
    width_range: tuple[float, float],
    nthread: int = 2,
    progress: Callable[[int], None] | None = None,
    client=None,
    loop: str = "pc",
) -> list[Scores]:
    """Optuna (TPE, seeded with ``seed``) over the same objective as the grid, ``trials``
    candidates asked in batches of 10: amplitude (V) linear in ``amp_range``, width
    (s^2/m^2) logarithmic in ``width_range``; each batch scored by :func:`score` at the
    scenarios' own durations (hold's 60 s, even in a study with a shorter hold). Needs optuna
    (the ``tune`` extra). The scores a batch."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=seed))
    found = []
    for start in range(0, trials, 10):
        batch = [study.ask() for _ in range(min(10, trials - start))]
        amps = [t.suggest_float("amplitude", *amp_range) for t in batch]
        widths = [t.suggest_float("width", *width_range, log=True) for t in batch]
        s = score(params, amps, widths, cases, nthread, progress, client=client, loop=loop)
        for i, trial in enumerate(batch):
            study.tell(trial, 1.0 if s.rejected[i] else float(s.worst_hunting[i]))
        found.append(s)
    return found


def score_paper(
    params: Params,
    cases: Sequence[Case],
    nthread: int = 2,
    progress: Callable[[int], None] | None = None,
    hold_duration: float | None = None,
    client=None,
    loop: str = "pc",
) -> Scores:
    """The baseline's own batch: the paper's eq. (13) setting (:data:`PAPER`, V and s^2/m^2)
    with its law (compensation dither), scored as :func:`score` does, for a study of another
    compensation (:func:`paper_in_grid`)."""
    return score(
        params.replace(compensation="dither"),
        [PAPER[0]],
        [PAPER[1]],
        cases,
        nthread,
        progress,
        hold_duration,
        client,
        loop,
    )


def grid(
    amp_range: tuple[float, float], width_range: tuple[float, float], n_amp: int, n_width: int
) -> tuple[np.ndarray, np.ndarray]:
    """Amplitudes linear, widths logarithmic; flattened (amplitude, width) pairs."""
    amps = np.linspace(*amp_range, n_amp)
    widths = np.geomspace(*width_range, n_width)
    a, w = np.meshgrid(amps, widths, indexing="ij")
    return a.ravel(), w.ravel()


def heatmap(
    scores: Scores,
    n_amp: int,
    n_width: int,
    path: Path,
    title: str,
    marks: dict[str, tuple[float, float]] | None = None,
) -> Path:
    """PNG of worst-case hunting (cm) over amplitude (V) x width (s^2/m^2); rejected
    candidates crossed. ``marks``: named (amplitude, width) points drawn on the grid (the
    paper's eq. (13), the chosen best), placed between the grid's cells by their values
    (amplitudes linear, widths logarithmic, as :func:`grid`), at its edge if outside."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    worst = scores.worst_hunting[: n_amp * n_width].reshape(n_amp, n_width) * 100
    rejected = scores.rejected[: n_amp * n_width].reshape(n_amp, n_width)
    amps = scores.amplitude[: n_amp * n_width].reshape(n_amp, n_width)[:, 0]
    widths = scores.width[: n_amp * n_width].reshape(n_amp, n_width)[0]
    fig, ax = plt.subplots(figsize=(8, 6))
    im = ax.imshow(
        np.where(rejected, np.nan, worst),
        origin="lower",
        aspect="auto",
        cmap="viridis_r",
        extent=[-0.5, n_width - 0.5, -0.5, n_amp - 0.5],
    )
    for i, j in zip(*np.nonzero(rejected)):
        ax.text(j, i, "×", ha="center", va="center", color="red", fontsize=12)
    for i in range(n_amp):
        for j in range(n_width):
            if not rejected[i, j]:
                ax.text(
                    j,
                    i,
                    f"{worst[i, j]:.1f}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if worst[i, j] > np.nanmedian(worst) else "black",
                )
    styles = {0: ("*", "red"), 1: ("o", "magenta"), 2: ("s", "cyan")}
    for k, (label, (amp, width)) in enumerate((marks or {}).items()):
        i = np.interp(amp, amps, np.arange(n_amp))
        j = np.interp(np.log(width), np.log(widths), np.arange(n_width))
        marker, color = styles[k % 3]
        ax.plot(j, i, marker, ms=14, mfc="none", mec=color, mew=2, label=label)
    if marks:
        ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.18), ncol=3, fontsize=8)
    ax.set_xticks(range(n_width), [f"{w:.3g}" for w in widths], rotation=45)
    ax.set_yticks(range(n_amp), [f"{a:.2f}" for a in amps])
    ax.set_xlabel("width [s²/m²]")
    ax.set_ylabel("amplitude [V]")
    ax.set_title("\n".join(textwrap.wrap(title, 80)), fontsize=10)  # a long title whole
    fig.colorbar(im, label="worst-case hunting amplitude [cm] (× = fell or hit a stop)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def paper_and_best(every: Scores, paper_scores: Scores) -> tuple[dict, dict | None]:
    """The :meth:`Scores.summary` of the paper's eq. (13) setting (the last candidate of
    ``paper_scores``) and of the best admissible candidate of ``every``, or None for the best
    when every candidate fell or hit an end stop in some case."""
    paper = paper_scores.summary(len(paper_scores.amplitude) - 1)
    try:
        best = every.summary(every.best())
    except ValueError:
        best = None
    return paper, best


def study_heatmap(
    scores: Scores,
    n_amp: int,
    n_width: int,
    out: Path,
    compensation: str,
    cases: Sequence[Case],
    paper: dict,
    best: dict | None,
) -> Path:
    """The study's :func:`heatmap`, OUT/COMPENSATION_heatmap.png: the grid's worst-case hunting
    (cm) with the paper's eq. (13) setting and the chosen best (``best``, if any) marked, by
    their amplitude (V) and width (s^2/m^2)."""
    marks = {"paper eq. (13)": (paper["amplitude"], paper["width"])}
    if best is not None:
        marks["chosen best"] = (best["amplitude"], best["width"])
    hold_cases = sum(c.scenario == "hold" for c in cases)
    return heatmap(
        scores,
        n_amp,
        n_width,
        out / f"{compensation}_heatmap.png",
        f"{compensation}: worst-case hunting over the {hold_cases} hold cases "
        f"({len(cases)} cases in all; × = fell or hit a stop in any of them)",
        marks,
    )


def summary_text(label: str, s: dict) -> str:
    """One candidate's :meth:`Scores.summary` as a line: amplitude V, width s^2/m^2, hunting
    cm, theta_pp rad, u_rms V, the falls and end-stop hits, and whether it was rejected."""
    state = "REJECTED" if s["rejected"] else "ok"
    return (
        f"{label:18s} amplitude {s['amplitude']:.3g} V width {s['width']:.3g}: "
        f"hunting worst {s['hunting_amplitude_worst'] * 100:.2f} cm mean "
        f"{s['hunting_amplitude_mean'] * 100:.2f} cm; theta_pp worst "
        f"{s['theta_pp_worst']:.4f} rad; u_rms worst {s['u_rms_worst']:.2f} V; "
        f"falls {s['falls']}; endstop hits {s['endstop_hits']} [{state}]"
    )


def recommendation(compensation: str, best: dict) -> str:
    """The best candidate as ``--set`` arguments for sim.py or hardware.py (amplitude V,
    width s^2/m^2)."""
    return (
        f"recommendation: --set compensation={compensation} "
        f"--set dither_amplitude={best['amplitude']:.3g} "
        f"--set dither_width={best['width']:.3g}"
    )
