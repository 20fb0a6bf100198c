"""Monte Carlo robustness: each controller setting on rigs drawn from the parameter uncertainty.

    python scripts/robustness.py --draws 200                          # swing-up, default ranges
    python scripts/robustness.py --ranges dr.toml --setting "" \
        --setting "centred_gain=1.0" --scheduler tcp://lab-pc:8786
    python scripts/robustness.py --scenario kick --ranges rigs/lab_ranges.toml --draws 500

For each ``--setting`` (``key=value,...`` overrides of controller/params.py; ``""`` is the
defaults) it runs ``--draws`` rigs, each with parameters drawn from ``--ranges`` (a
randomisation file, controller/randomise.py: [low, high] ranges, ``fraction`` with ``vary``,
or ``fit = "rigs/NAME.toml"`` for a fit's 95 % intervals; model parameters only). By default:
cart_friction +-30 %, motor_gain and motor_damping +-10 %. It prints and writes, per setting,
the probability of catching the rod, of falling and of touching an end stop, with Wilson 95 %
intervals: ``OUT/results.csv`` (one row a run), ``OUT/summary.csv`` and ``OUT/summary.png``.
An interrupted study keeps every finished chunk; run the same command again to resume it.
"""

from __future__ import annotations

from pathlib import Path

from cli import (
    add_param_args,
    parser_for,
    add_scheduler_arg,
    fail,
    format_table,
    open_cluster,
    params_from_args,
    run_main,
)

DEFAULT_RANGES = {"cart_friction": 0.3, "motor_gain": 0.1, "motor_damping": 0.1}


def main(argv: list[str] | None = None) -> int:
    parser = parser_for(__doc__)
    parser.add_argument(
        "--scenario",
        default="swingup",
        choices=["swingup", "hold", "kick"],
        help="the closed-loop experiment each drawn rig runs",
    )
    parser.add_argument("--draws", type=int, default=100, help="rigs per setting")
    parser.add_argument(
        "--setting",
        action="append",
        metavar="KEY=VALUE,...",
        help="a controller setting to compare (repeat; '' = the defaults)",
    )
    parser.add_argument(
        "--ranges",
        metavar="FILE.toml",
        help="the parameter uncertainty (default: "
        + ", ".join(f"{n} +/- {f * 100:g} %%" for n, f in sorted(DEFAULT_RANGES.items()))
        + ")",
    )
    parser.add_argument("--duration", type=float, help="s (the scenario's by default)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the draws")
    parser.add_argument("--chunk", type=int, default=25, help="draws a task (a batch)")
    parser.add_argument("--out", default="runs/robustness", help="folder of the results")
    add_scheduler_arg(parser)
    add_param_args(parser)
    args = parser.parse_args(argv)
    return run_main(
        _run, args, "during the study; the finished chunks are kept in the results: run again"
    )


def _run(args) -> int:
    from tqdm import tqdm

    from controller.params import ParamError
    from controller.randomise import load_randomisation
    from twin.studies import robustness

    params = params_from_args(args)
    try:
        if args.ranges:
            ranges = load_randomisation(args.ranges, params)
        else:
            ranges = robustness.around(params, DEFAULT_RANGES)
        settings = robustness.parse_settings(args.setting or [""], params)
        study = robustness.Study(
            args.scenario, settings, ranges, args.draws, args.seed, args.duration, args.chunk
        )
    except (ParamError, ValueError) as exc:
        fail(str(exc), code=2)
    out = Path(args.out)
    total = len(study.chunks())
    with open_cluster(args.scheduler) as client, tqdm(total=total, desc="chunks") as bar:
        try:
            rows = robustness.run_study(study, params, out, client, bar.update)
        except ValueError as exc:
            fail(str(exc), code=2)
    summary = robustness.summarise(study, rows)
    robustness.write_summary(summary, out / "summary.csv")
    png = robustness.plot(
        summary, out / "summary.png", f"{args.scenario}: {args.draws} rigs a setting"
    )
    for line in summary:
        print(format_table(line))
    print(f"results: {out / 'results.csv'}; summary: {out / 'summary.csv'}; plot: {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
