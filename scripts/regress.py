"""Headless regression run: did a change make control better or worse, and how sure is that?

    python scripts/regress.py                              # exit 1 on any regression
    python scripts/regress.py --set cart_friction=1.248    # a rig 4 % stiffer: reports, exits 1
    python scripts/regress.py --update                     # refresh twin/studies/baselines.json
    python scripts/regress.py --loop mcu                   # the MCU's law (baselines_mcu.json)

Every closed-loop scenario runs over 30 seeds on the batch; each metric's mean change against
the committed baselines is printed with its paired 95 % interval and a verdict (worse, better,
no change, unclear) against a practical threshold (twin/studies/regress.py, THRESHOLDS). A plot of
the per-seed changes is written too. The paper's bars are checked on every run.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cli import quiet_startup_interrupts

quiet_startup_interrupts("nothing was run or written")

from cli import add_param_args, fail, normal_interrupts, parser_for, params_from_args
from twin.studies import regress


def _parser():
    parser = parser_for(__doc__)
    parser.add_argument(
        "--seeds",
        type=int,
        default=len(regress.SEEDS),
        metavar="N",
        help=f"seeds 0..N-1 a scenario (default {len(regress.SEEDS)}, as the baselines)",
    )
    parser.add_argument(
        "--update", action="store_true", help="write the results as the new baselines"
    )
    parser.add_argument(
        "--scenarios",
        nargs="+",
        choices=regress.CLOSED_LOOP,
        default=list(regress.CLOSED_LOOP),
        help="the scenarios to run (default: every closed-loop one)",
    )
    parser.add_argument("--threads", type=int, default=2, help="rollout threads (default 2)")
    _add_loop_and_plot_args(parser)
    add_param_args(parser)
    return parser


def _add_loop_and_plot_args(parser) -> None:
    parser.add_argument(
        "--loop",
        choices=("pc", "mcu"),
        default="pc",
        help="who closes the loop: pc (default: the PC's 50 Hz supervisor, on the batch) or mcu "
        "(the MCU's integer law at 1600 Hz, twin/mcu_loop.py, a run a seed; its own "
        "baselines, twin/studies/baselines_mcu.json)",
    )
    parser.add_argument(
        "--plot",
        type=Path,
        default=Path("regress.png"),
        metavar="PATH.png",
        help="where the plot of per-seed changes goes (default regress.png)",
    )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    normal_interrupts()
    params = params_from_args(args)
    seeds = range(args.seeds)
    baselines = regress.BASELINES_MCU if args.loop == "mcu" else regress.BASELINES

    def said(name: str, seconds: float) -> None:
        print(f"{name}: {args.seeds} seeds run in {seconds:.1f} s", file=sys.stderr, flush=True)

    results: dict = {}
    try:
        regress.evaluate(params, seeds, args.scenarios, args.threads, args.loop, results, said)
    except KeyboardInterrupt:
        _interrupted(results, args, baselines, seeds)
    if args.update:
        return _update(results, args, baselines, seeds)
    return _report(results, args, baselines, seeds)


def _update(results: dict, args, baselines: Path, seeds) -> int:
    """--update: the results as the new baselines; every scenario's, or none."""
    if args.scenarios != list(regress.CLOSED_LOOP):
        print("error: --update writes every scenario's baselines: drop --scenarios")
        return 2
    regress.save_baselines(results, seeds, baselines)
    print(f"baselines written to {baselines} ({len(results)} scenarios x {args.seeds})")
    return 0


def _report(results: dict, args, baselines: Path, seeds) -> int:
    """The table of changes, the plot, the verdicts' counts and the regressions; exit 1 on
    any regression, 2 if the baselines were run over other seeds."""
    try:
        changes, regressions = regress.compare(
            results, regress.load_baselines(baselines), seeds, bars=args.loop == "pc"
        )
    except ValueError as exc:
        print(f"error: {exc}")
        return 2
    print(regress.table(changes))
    if args.loop == "mcu":
        print("the paper's bars describe its 50 Hz loop: the MCU's is held to its baselines only")
    print(f"plot of the per-seed changes: {regress.plot(changes, args.plot)}")
    print(regress.summary(changes, len(results), args.seeds))
    if regressions:
        print("REGRESSIONS:")
        for line in regressions:
            print(f"  {line}")
        return 1
    print("no regressions")
    return 0


def _interrupted(results: dict, args, baselines: Path, seeds) -> None:
    """Ctrl-C: the table of the scenarios that finished (none is written as a baseline), then
    one line, exit 130."""
    if args.update:
        fail("interrupted by Ctrl-C; no baseline was written", 130)
    if not results:
        fail("interrupted by Ctrl-C; no scenario had finished", 130)
    base = regress.load_baselines(baselines)
    changes, _ = regress.compare(results, base, seeds, bars=args.loop == "pc")
    print(regress.table(changes))
    fail(
        f"interrupted by Ctrl-C; the table above has the scenarios that finished "
        f"({', '.join(results)})",
        130,
    )


if __name__ == "__main__":
    raise SystemExit(main())
