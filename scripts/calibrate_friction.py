"""Calibrate cart_friction so the twin hunts like the paper's rig (Fig. 7: about 10 cm).

    python scripts/calibrate_friction.py [--frictions 1.1 1.2 1.22 1.25 1.3] [--seeds 0 1 2 3 4]

For each friction level it runs `hold` (the hunting, paper Fig. 7) and `release` (the settled
response, paper Fig. 8) over the seeds with every other parameter as given, prints a table, and
recommends the level in the middle of the band that meets both bars: 0.07 <= hunting_amplitude
<= 0.13 m in `hold`, and theta_late_max < 0.035 rad in `release`.
"""

from __future__ import annotations

from cli import quiet_startup_interrupts

quiet_startup_interrupts("nothing was run")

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
from controller.scenarios import HUNTING_BAND as HUNT_BAND
from controller.scenarios import RELEASE_SETTLED as RELEASE_BAR
from controller.scenarios import get_scenario
from twin.scenarios import run_scenario


def _job(args):
    params, friction, seed = args
    p = params.replace(cart_friction=friction)
    hold, _ = run_scenario("hold", get_scenario("hold").base_params(p), seed)
    release, _ = run_scenario("release", get_scenario("release").base_params(p), seed)
    return (
        friction,
        seed,
        hold["hunting_amplitude"],
        hold["theta_late_max"],
        release["theta_late_max"],
        hold["fell"] or release["fell"],
    )


def _parser():
    parser = parser_for(__doc__)
    parser.add_argument(
        "--frictions",
        type=float,
        nargs="+",
        default=[1.1, 1.15, 1.2, 1.22, 1.25, 1.3, 1.4],
        help="cart friction F_c values to try, N",
    )
    parser.add_argument(
        "--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="noise seeds a value"
    )
    add_scheduler_arg(parser)
    add_param_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    normal_interrupts()
    params = params_from_args(args)
    jobs = [(params, f, s) for f in args.frictions for s in args.seeds]
    from twin.studies import sweep

    finished: dict = {}
    try:
        with (
            open_cluster(args.scheduler) as client,
            tqdm(total=len(jobs), desc="hold+release") as bar,
        ):
            results = sweep.map_jobs(client, _job, jobs, bar.update, finished=finished)
    except KeyboardInterrupt:
        _interrupted(finished, args, len(jobs))
    feasible = _table(args.frictions, results)
    if not feasible:
        print("no friction level meets both bars; widen --frictions")
        return 1
    best = feasible[len(feasible) // 2]
    print(f"recommended: --set cart_friction={best:g}  (feasible: {feasible})")
    return 0


def _interrupted(finished: dict, args, jobs: int) -> None:
    """Ctrl-C: the table of the levels whose every seed finished, then one line, exit 130."""
    done = [finished[k] for k in sorted(finished)]
    levels = [f for f in args.frictions if sum(r[0] == f for r in done) == len(args.seeds)]
    if levels:
        _table(levels, done)
    kept = f"the table above has the levels whose every seed finished ({len(levels)})"
    fail(
        f"interrupted by Ctrl-C after {len(done)} of {jobs} runs; "
        + (kept if levels else "no friction level had finished"),
        130,
    )


def _table(frictions, results) -> list[float]:
    """Print a row a friction level; return the levels that meet both bars."""
    print(
        f"{'friction N':>10s} {'hunt min':>9s} {'hunt max':>9s} {'hold th':>8s} "
        f"{'release th':>10s}  ok"
    )
    feasible = []
    for f in frictions:
        rows = [r for r in results if r[0] == f]
        hunt = [r[2] for r in rows]
        hold_th = max(r[3] for r in rows)
        rel_th = max(r[4] for r in rows)
        ok = (
            HUNT_BAND[0] <= min(hunt)
            and max(hunt) <= HUNT_BAND[1]
            and rel_th < RELEASE_BAR
            and not any(r[5] for r in rows)
        )
        if ok:
            feasible.append(f)
        print(
            f"{f:10.3f} {min(hunt):9.4f} {max(hunt):9.4f} {hold_th:8.4f} {rel_th:10.4f}  "
            f"{'yes' if ok else 'no'}"
        )
    return feasible


if __name__ == "__main__":
    raise SystemExit(main())
