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

import numpy as np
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
from twin import tuning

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


def optimise(
    params, cases, trials: int, seed: int, amp_range, width_range, threads, bar, client, loop="pc"
):
    """Optuna (TPE) over the same objective, asked in batches of 10 candidates."""
    optuna = require_optuna()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=seed))
    found = []
    for start in range(0, trials, 10):
        batch = [study.ask() for _ in range(min(10, trials - start))]
        amps = [t.suggest_float("amplitude", *amp_range) for t in batch]
        widths = [t.suggest_float("width", *width_range, log=True) for t in batch]
        s = tuning.score(params, amps, widths, cases, threads, bar.update, client=client, loop=loop)
        for i, trial in enumerate(batch):
            study.tell(trial, 1.0 if s.rejected[i] else float(s.worst_hunting[i]))
        found.append(s)
    return found


def main(argv: list[str] | None = None) -> int:
    parser = parser_for(__doc__)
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
    parser.add_argument("--spread", type=float, default=0.3, help="friction +-fraction")
    parser.add_argument("--levels", type=int, default=4, help="friction levels")
    parser.add_argument("--seeds", type=int, default=3, help="hold seeds a friction level")
    parser.add_argument("--no-kick", action="store_true", help="score hold only")
    parser.add_argument(
        "--duration", type=float, help=f"hold length, s (default {HOLD.duration:g})"
    )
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
    add_param_args(parser)
    args = parser.parse_args(argv)
    params = tuning.scoring_params(params_from_args(args))  # each batch adds its scenario's
    hold_s = HOLD.duration if args.duration is None else args.duration
    if args.optimise:
        require_optuna()  # before the grid: fail in a second, not in minutes
    n_amp, n_width = parse_grid(args.grid)
    amps, widths = tuning.grid(tuple(args.amplitude), tuple(args.width), n_amp, n_width)
    paper_in_batch = params.compensation == "dither"
    if paper_in_batch:  # the paper's eq. (13) setting, scored alongside
        amps = np.append(amps, tuning.PAPER[0])
        widths = np.append(widths, tuning.PAPER[1])
    cases = [
        tuning.Case(c.scenario, c.friction, c.seed + args.seed)
        for c in tuning.make_cases(params, args.spread, args.levels, args.seeds, not args.no_kick)
    ]

    seconds = {
        name: hold_s if name == "hold" else get_scenario(name).duration
        for name in dict.fromkeys(k.scenario for k in cases)
    }
    periods = sum(round(d * params.control_rate) for d in seconds.values())
    total = periods * (1 + -(-args.optimise // 10) + (not paper_in_batch))
    hold_cases = sum(c.scenario == "hold" for c in cases)
    print(
        f"compensation: {params.compensation}; {len(amps)} candidates x {len(cases)} cases "
        f"({hold_cases} hold x {hold_s:g} s, {len(cases) - hold_cases} kick x "
        f"{get_scenario('kick').duration:g} s); "
        f"x_noise {params.x_noise:.3g} m, theta_noise {params.theta_noise:.3g} rad, "
        f"latency {params.latency * 1e3:g} ms; frictions "
        f"{sorted({round(c.friction, 3) for c in cases})} N"
    )
    print(f"objective: {tuning.OBJECTIVE}")
    t0 = time.perf_counter()
    out = Path(args.out)
    csv, kept = out / f"{params.compensation}.csv", None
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
            extra = (
                optimise(
                    params,
                    cases,
                    args.optimise,
                    args.seed,
                    tuple(args.amplitude),
                    tuple(args.width),
                    args.threads,
                    bar,
                    client,
                    args.loop,
                )
                if args.optimise
                else []
            )
            paper_scores = (
                scores
                if paper_in_batch
                else tuning.score(
                    params.replace(compensation="dither"),
                    [tuning.PAPER[0]],
                    [tuning.PAPER[1]],
                    cases,
                    threads,
                    bar.update,
                    hold_s,
                    client,
                    args.loop,
                )
            )
    except KeyboardInterrupt:  # the grid's batch, the optimiser, the cluster or bar's start
        fail(f"interrupted by Ctrl-C; {kept or 'nothing was written'}", 130)
    wall = time.perf_counter() - t0
    every = sum(extra, scores)
    paper = paper_scores.summary(len(paper_scores.amplitude) - 1)
    try:
        best = every.summary(every.best())
    except ValueError:
        best = None
    marks = {"paper eq. (13)": (paper["amplitude"], paper["width"])}
    if best is not None:
        marks["chosen best"] = (best["amplitude"], best["width"])
    png = tuning.heatmap(
        scores,
        n_amp,
        n_width,
        out / f"{params.compensation}_heatmap.png",
        f"{params.compensation}: worst-case hunting over the {hold_cases} hold cases "
        f"({len(cases)} cases in all; × = fell or hit a stop in any of them)",
        marks,
    )
    sim_s = len(every.amplitude) * sum(seconds[c.scenario] for c in cases)
    print(
        f"scored {len(every.amplitude)} candidates in {wall:.1f} s wall "
        f"({sim_s / wall:.0f} simulated s per wall s); CSV {out}/{params.compensation}.csv; "
        f"heatmap {png}"
    )
    _print_summary("paper eq. (13)", paper)
    if best is None:
        print("no candidate survived every case (all fell or hit a stop)")
        return 1
    _print_summary("best", best)
    ratio = best["hunting_amplitude_worst"] / paper["hunting_amplitude_worst"]
    print(f"worst-case hunting: best / paper = {ratio:.3f}")
    print(
        f"recommendation: --set compensation={params.compensation} "
        f"--set dither_amplitude={best['amplitude']:.3g} "
        f"--set dither_width={best['width']:.3g}"
    )
    return 0


def _print_summary(label: str, s: dict) -> None:
    state = "REJECTED" if s["rejected"] else "ok"
    print(
        f"{label:18s} amplitude {s['amplitude']:.3g} V width {s['width']:.3g}: "
        f"hunting worst {s['hunting_amplitude_worst'] * 100:.2f} cm mean "
        f"{s['hunting_amplitude_mean'] * 100:.2f} cm; theta_pp worst "
        f"{s['theta_pp_worst']:.4f} rad; u_rms worst {s['u_rms_worst']:.2f} V; "
        f"falls {s['falls']}; endstop hits {s['endstop_hits']} [{state}]"
    )


if __name__ == "__main__":
    normal_interrupts()
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:  # before the scoring, or after it (the heat map, the summary)
        fail("interrupted by Ctrl-C; a CSV in --out, if there is one, is whole", 130)
