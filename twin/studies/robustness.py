"""A Monte Carlo robustness study: each controller setting on many rigs drawn from the
parameter uncertainty, in chunks that can run on a Dask cluster (twin/studies/sweep.py).

Draw k of a study is ``randomisation.draw(params, default_rng([seed, k]))``; its rig's seed is
from ``SeedSequence([seed, k])``. A chunk is one setting and a run of draws, run as one batch
(twin/studies/batch.py). Each result row depends only on the study and its (setting, draw), so a
cluster, a local run and a resumed run give the same rows; the CSV is written sorted.

The outcomes of a run: ``caught`` (the LQR caught the rod: a ``caught_at`` time), ``fell``
(the metrics' fall: out of the LQR region in the last 2 s, after a catch) and ``touched`` (an
end-stop hit). Their probabilities per setting come with Wilson 95 % intervals
(scipy.stats.binomtest).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from controller.overrides import parse_set_args, with_overrides
from controller.params import Params
from controller.randomise import Randomisation
from twin.studies.batch import MODEL_PARAMETERS, Case, run_batch

OUTCOMES = ("caught", "fell", "touched")


@dataclasses.dataclass(frozen=True)
class Study:
    """What a study runs: ``settings`` are override dicts (as ``--set``), one per controller
    setting; ``draws`` rigs each; ``chunk`` draws a task."""

    scenario: str
    settings: tuple[tuple[tuple[str, str], ...], ...]
    randomisation: Randomisation
    draws: int
    seed: int = 0
    duration: float | None = None
    chunk: int = 25

    def __post_init__(self) -> None:
        other = [n for n, _, _ in self.randomisation.ranges if n not in MODEL_PARAMETERS]
        if other:
            raise ValueError(
                f"a robustness study draws only model parameters ({', '.join(MODEL_PARAMETERS)}); "
                f"not {', '.join(other)}"
            )
        if self.draws < 1 or self.chunk < 1:
            raise ValueError(f"draws {self.draws} and chunk {self.chunk} must be at least 1")

    def names(self) -> list[str]:
        """The drawn parameters' names, sorted."""
        return [n for n, _, _ in self.randomisation.ranges]

    def label(self, s: int) -> str:
        """Setting ``s`` as text: ``key=value,...`` or ``default``."""
        return ",".join(f"{k}={v}" for k, v in self.settings[s]) or "default"

    def chunks(self) -> list[tuple[int, int, int]]:
        """(setting, first draw, end draw) of every chunk."""
        return [
            (s, k, min(k + self.chunk, self.draws))
            for s in range(len(self.settings))
            for k in range(0, self.draws, self.chunk)
        ]

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)


def around(params: Params, fractions: Mapping[str, float]) -> Randomisation:
    """Each named parameter drawn within +/- its fraction (0.3: 30 %) of its value in
    ``params``, in its own unit; the names sorted."""
    return Randomisation(
        tuple(
            (n, getattr(params, n) * (1 - f), getattr(params, n) * (1 + f))
            for n, f in sorted(fractions.items())
        )
    )


def parse_settings(texts: Sequence[str], params: Params) -> tuple[tuple[tuple[str, str], ...], ...]:
    """A study's settings from ``--setting`` texts: ``key=value,...`` overrides of
    controller/params.py (its units), ``""`` the defaults. Each is checked against ``params``
    now, not on a worker: a bad key or value raises ParamError."""
    settings = []
    for text in texts:
        items = parse_set_args([t for t in text.split(",") if t.strip()])
        with_overrides(params, items)  # checked now, not on a worker
        settings.append(tuple(sorted(items.items())))
    return tuple(settings)


def draw_case(study: Study, params: Params, k: int) -> Case:
    """The rig of draw ``k``: its parameters and seed (see the module's docstring)."""
    drawn = study.randomisation.draw(params, np.random.default_rng([study.seed, k]))
    seed = int(np.random.SeedSequence([study.seed, k]).generate_state(1)[0])
    changes = tuple((n, getattr(drawn, n)) for n in study.names() if n != "cart_friction")
    return Case(study.scenario, drawn.cart_friction, seed, changes)


def run_chunk(study: Study, params: Params, chunk: tuple[int, int, int]) -> list[dict]:
    """The result rows of one chunk, run as one batch (on a worker, or here)."""
    s, first, end = chunk
    setting = with_overrides(params, dict(study.settings[s]))
    cases = [draw_case(study, params, k) for k in range(first, end)]
    m = run_batch(
        setting,
        [setting.dither_amplitude],
        [setting.dither_width],
        cases,
        study.duration,
        nthread=1,
    )
    rows = []
    for j, (k, case) in enumerate(zip(range(first, end), cases)):
        values = case.params(params)
        caught_at = m["caught_at"][0, j]
        rows.append(
            {
                "setting": study.label(s),
                "draw": k,
                "seed": case.seed,
                **{n: repr(getattr(values, n)) for n in study.names()},
                "caught": int(caught_at is not None),
                "fell": int(m["fell"][0, j] is True),
                "touched": int(m["endstop_hits"][0, j] > 0),
                "caught_at": "" if caught_at is None else repr(float(caught_at)),
                "max_abs_x": repr(float(m["max_abs_x"][0, j])),
            }
        )
    return rows


def columns(study: Study) -> list[str]:
    return ["setting", "draw", "seed", *study.names(), *OUTCOMES, "caught_at", "max_abs_x"]


def run_study(
    study: Study,
    params: Params,
    out: Path,
    client=None,
    progress: Callable[[int], None] | None = None,
) -> list[dict]:
    """Run the chunks not yet in ``out/results.csv`` (a resumed study keeps what finished),
    appending each finished chunk's rows at once; then write the CSV sorted. Returns the rows.

    Raises:
        ValueError: ``out`` holds another study's results.
    """
    from twin.studies import sweep

    out.mkdir(parents=True, exist_ok=True)
    config, results = out / "study.json", out / "results.csv"
    if config.exists() and config.read_text() != study.to_json():
        raise ValueError(
            f"{out} holds the results of another study ({config}); give a new --out, or "
            "delete the folder to start over"
        )
    config.write_text(study.to_json())
    rows = _read(results) if results.exists() else []
    if rows:  # rewritten whole: a row cut short by an interruption is dropped, and redone
        _write(results, rows, columns(study))
    have = {(r["setting"], int(r["draw"])) for r in rows}
    todo = [
        c
        for c in study.chunks()
        if any((study.label(c[0]), k) not in have for k in range(c[1], c[2]))
    ]
    fh = results.open("a", newline="")
    writer = csv.DictWriter(fh, columns(study))
    if not rows:
        writer.writeheader()

    def done(k: int, chunk_rows: list[dict]) -> None:
        writer.writerows(chunk_rows)
        fh.flush()
        rows.extend(chunk_rows)
        if progress is not None:
            progress(1)

    if progress is not None:
        progress(len(study.chunks()) - len(todo))
    try:
        sweep.run_chunks(client, functools.partial(run_chunk, study, params), todo, done)
    finally:
        fh.close()
    order = {study.label(s): s for s in range(len(study.settings))}
    rows = sorted(
        {(r["setting"], int(r["draw"])): r for r in rows}.values(),
        key=lambda r: (order[r["setting"]], int(r["draw"])),
    )
    _write(results, rows, columns(study))
    return rows


def summarise(study: Study, rows: Sequence[dict]) -> list[dict]:
    """Per setting: the runs, and each outcome's probability with its Wilson 95 % interval."""
    from scipy.stats import binomtest

    out = []
    for s in range(len(study.settings)):
        mine = [r for r in rows if r["setting"] == study.label(s)]
        line = {"setting": study.label(s), "runs": len(mine)}
        for name in OUTCOMES:
            hits = sum(int(r[name]) for r in mine)
            ci = binomtest(hits, len(mine)).proportion_ci(0.95, method="wilson")
            line[f"p_{name}"] = hits / len(mine)
            line[f"p_{name}_low"], line[f"p_{name}_high"] = ci.low, ci.high
        out.append(line)
    return out


def write_summary(summary: Sequence[dict], path: Path) -> None:
    """The :func:`summarise` lines as a CSV, a row a setting (probabilities as fractions)."""
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, list(summary[0]))
        writer.writeheader()
        writer.writerows(summary)


def plot(summary: Sequence[dict], path: Path, title: str) -> Path:
    """Bar chart of each setting's outcome probabilities with their intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(6, 2.2 * len(summary)), 4))
    width = 0.8 / len(OUTCOMES)
    for j, name in enumerate(OUTCOMES):
        x = np.arange(len(summary)) + (j - 1) * width
        p = np.array([s[f"p_{name}"] for s in summary])
        err = np.array(
            [
                [s[f"p_{name}"] - s[f"p_{name}_low"], s[f"p_{name}_high"] - s[f"p_{name}"]]
                for s in summary
            ]
        ).T
        ax.bar(x, p, width, yerr=err, capsize=3, label=name)
    ax.set_xticks(np.arange(len(summary)), [s["setting"] for s in summary], fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("probability (Wilson 95 % interval)")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _read(path: Path) -> list[dict]:
    with path.open(newline="") as fh:
        return [r for r in csv.DictReader(fh) if r.get("max_abs_x")]  # a cut last row is redone


def _write(path: Path, rows: Sequence[dict], header: list[str]) -> None:
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, header)
        writer.writeheader()
        writer.writerows({k: r[k] for k in header} for r in rows)
    tmp.replace(path)
