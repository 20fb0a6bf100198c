"""Tune the stiction compensation in the calibrated twin: a batched, robust sweep.

    python scripts/tune_dither.py                           # 10x10 grid of the paper's law
    python scripts/tune_dither.py --set compensation=feedforward
    python scripts/tune_dither.py --grid 6x6 --amplitude 1 4 --width 1 100 \
        --optimise 40

Every candidate runs `hold` (60 s) over 3 seeds x 4 friction levels (+-30 % of the calibrated
value) and `kick` at the 4 friction levels, with sensor noise and latency on. The paper's
eq. (13) at (1.5 V, 20) is always scored too, as the baseline. Writes a CSV of every
candidate x case and a heatmap PNG, and prints the recommendation as --set arguments for
sim.py or hardware.py.
"""

from __future__ import annotations

import time
from pathlib import Path

from cli import quiet_startup_interrupts

quiet_startup_interrupts("nothing was scored or written")

from tqdm import tqdm

from cli import (
    add_param_args,
    add_scheduler_arg,
    fail,
    normal_interrupts,
    open_cluster,
    params_from_args,
    parser_for,
)
from controller.scenarios import get_scenario
from twin.studies import tuning

HOLD = get_scenario("hold")


def parse_grid(text: str) -> tuple[int, int]:
    try:
        a, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        fail(f"--grid {text!r} must be AxW, e.g. 10x10", code=2)
    if a < 1 or w < 1:
        fail(f"--grid {text!r} needs at least 1x1", code=2)
    return a, w


def require_optuna():
    """optuna, or a clear error before any work is done."""
    try:
        import optuna
    except ImportError:
        fail(
            "--optimise needs optuna, which is not installed: pip install -e '.[tune]' "
            "(or run without --optimise)",
            code=2,
        )
    return optuna


def _parser():
    parser = parser_for(__doc__)
    _add_search_args(parser)
    parser.add_argument("--spread", type=float, default=0.3, help="friction +-fraction")
    parser.add_argument("--levels", type=int, default=4, help="friction levels")
    parser.add_argument("--seeds", type=int, default=3, help="hold seeds a friction level")
    parser.add_argument("--no-kick", action="store_true", help="score hold only")
    parser.add_argument(
        "--duration", type=float, help=f"hold length, s (default {HOLD.duration:g})"
    )
    _add_run_args(parser)
    add_param_args(parser)
    return parser


def _add_search_args(parser) -> None:
    """The grid of candidates and its ranges."""
    parser.add_argument("--grid", default="10x10", help="amplitudes x widths (default 10x10)")
    parser.add_argument(
        "--amplitude",
        type=float,
        nargs=2,
        default=[0.0, 5.0],
        metavar=("LO", "HI"),
        help="V, linear (default 0 5)",
    )
    parser.add_argument(
        "--width",
        type=float,
        nargs=2,
        default=[1.0, 300.0],
        metavar=("LO", "HI"),
        help="s^2/m^2, logarithmic (default 1 300)",
    )


def _add_run_args(parser) -> None:
    """The optimiser after the grid, where and how the study runs, and where its files go."""
    parser.add_argument(
        "--optimise",
        type=int,
        default=0,
        metavar="N",
        help="after the grid, N optuna trials (batched)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seeds the cases and optuna")
    parser.add_argument("--threads", type=int, default=2, help="mujoco.rollout threads a batch")
    add_scheduler_arg(parser)
    parser.add_argument("--out", default="runs/tune", help="folder for the CSV and PNG")
    parser.add_argument(
        "--loop",
        choices=("pc", "mcu"),
        default="pc",
        help="who closes the loop: pc (default: the PC's 50 Hz loop, on the batch) or mcu (the "
        "MCU's integer law at 1600 Hz, twin/mcu_loop.py: a run a candidate and case, so give "
        "a small --grid and --duration)",
    )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    params = tuning.scoring_params(params_from_args(args))  # each batch adds its scenario's
    hold_s = HOLD.duration if args.duration is None else args.duration
    if args.optimise:
        require_optuna()  # before the grid: fail in a second, not in minutes
    n_amp, n_width = parse_grid(args.grid)
    amps, widths = tuning.candidates(
        params, tuple(args.amplitude), tuple(args.width), n_amp, n_width
    )
    cases = tuning.make_cases(
        params, args.spread, args.levels, args.seeds, not args.no_kick, args.seed
    )
    print(tuning.describe(params, len(amps), cases, hold_s))
    print(f"objective: {tuning.OBJECTIVE}")
    t0 = time.perf_counter()
    scores, extra, paper_scores = _score_all(args, params, amps, widths, cases, hold_s)
    wall = time.perf_counter() - t0
    every = sum(extra, scores)
    paper, best = tuning.paper_and_best(every, paper_scores)
    out = Path(args.out)
    png = tuning.study_heatmap(scores, n_amp, n_width, out, params.compensation, cases, paper, best)
    seconds = tuning.case_seconds(cases, hold_s)
    sim_s = len(every.amplitude) * sum(seconds[c.scenario] for c in cases)
    print(
        f"scored {len(every.amplitude)} candidates in {wall:.1f} s wall "
        f"({sim_s / wall:.0f} simulated s per wall s); CSV {out}/{params.compensation}.csv; "
        f"heatmap {png}"
    )
    return _print_verdict(params.compensation, paper, best)


def _score_all(args, params, amps, widths, cases, hold_s):
    """The grid (its CSV written as soon as it is scored), the optimiser's batches and the
    paper's setting, under one progress bar. Ctrl-C is one line, exit 130, saying what was
    kept."""
    csv, kept = Path(args.out) / f"{params.compensation}.csv", None
    total = tuning.progress_total(params, cases, hold_s, args.optimise)
    try:
        with (
            open_cluster(args.scheduler, args.threads) as client,
            tqdm(total=total, desc="control periods (all candidates at once)") as bar,
        ):
            threads = args.threads if client is None else 1  # a worker's threads run its chunks
            scores = tuning.score(
                params, amps, widths, cases, threads, bar.update, hold_s, client, args.loop
            )
            scores.write_csv(csv, params.compensation)  # whole or not at all; kept from here
            kept = f"the grid is scored: its scores are in {csv}"
            extra = _optimise(args, params, cases, bar.update, client) if args.optimise else []
            paper_scores = (
                scores
                if tuning.paper_in_grid(params)
                else tuning.score_paper(
                    params, cases, threads, bar.update, hold_s, client, args.loop
                )
            )
    except KeyboardInterrupt:  # the grid's batch, the optimiser, the cluster or bar's start
        fail(f"interrupted by Ctrl-C; {kept or 'nothing was written'}", 130)
    return scores, extra, paper_scores


def _optimise(args, params, cases, progress, client) -> list:
    """--optimise N: optuna's trials after the grid, --threads rollout threads a batch."""
    return tuning.optimise(
        params,
        cases,
        args.optimise,
        args.seed,
        tuple(args.amplitude),
        tuple(args.width),
        args.threads,
        progress,
        client,
        args.loop,
    )


def _print_verdict(compensation: str, paper: dict, best: dict | None) -> int:
    """The paper's and the best candidate's lines, and the recommendation; exit 1 if no
    candidate survived every case."""
    print(tuning.summary_text("paper eq. (13)", paper))
    if best is None:
        print("no candidate survived every case (all fell or hit a stop)")
        return 1
    print(tuning.summary_text("best", best))
    ratio = best["hunting_amplitude_worst"] / paper["hunting_amplitude_worst"]
    print(f"worst-case hunting: best / paper = {ratio:.3f}")
    print(tuning.recommendation(compensation, best))
    return 0


if __name__ == "__main__":
    normal_interrupts()
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:  # before the scoring, or after it (the heat map, the summary)
        fail("interrupted by Ctrl-C; a CSV in --out, if there is one, is whole", 130)
