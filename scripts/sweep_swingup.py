"""The sweep that chose the `centred` swing-up's constants (docs/swingup.md).

    python scripts/sweep_swingup.py

Every candidate (centred_gain K', centred_friction_ff, centred_x_gain, centred_voltage) runs
`swingup` and `kick` at five friction levels around the calibrated one. A candidate passes a
case when swingup is caught within 20 s and stays up, kick ends balanced (|theta| < 0.05 rad over
the last 5 s), and the cart stays 1 cm clear of both end stops. Candidates are ranked by passed
cases, then by the worst catch time.
"""

from __future__ import annotations

import itertools
from tqdm import tqdm

from cli import add_param_args, add_scheduler_arg, parser_for, open_cluster, params_from_args
from controller.scenarios import CATCH_WITHIN, KICK_SETTLED
from twin.scenarios import run_scenario

DESC = "candidates x cases"
FRICTIONS = (0.9, 1.1, 1.22, 1.4, 1.6)
GRID = {
    "centred_gain": (9.0, 20.0, 30.0, 40.0),
    "centred_friction_ff": (2.0, 2.4, 2.8, 3.2),
    "centred_x_gain": (0.0, 5.0),
    "centred_voltage": (8.0, 10.0),
}


def _case(args):
    params, friction = args
    p = params.replace(cart_friction=friction)
    s, _ = run_scenario("swingup", p)
    k, _ = run_scenario("kick", p)
    clear = p.x_limit - 0.01
    ok = (
        s["caught_at"] is not None
        and s["caught_at"] <= CATCH_WITHIN
        and s["theta_late_max"] < KICK_SETTLED
        and k["theta_late_max"] < KICK_SETTLED
        and max(s["max_abs_x"], k["max_abs_x"]) < clear
    )
    return ok, s["caught_at"]


def main(argv: list[str] | None = None) -> int:
    parser = parser_for(__doc__)
    add_scheduler_arg(parser)
    add_param_args(parser)
    args = parser.parse_args(argv)
    params = params_from_args(args)
    candidates = [dict(zip(GRID, values)) for values in itertools.product(*GRID.values())]
    jobs = [(params.replace(swingup_law="centred", **c), f) for c in candidates for f in FRICTIONS]
    from twin.studies import sweep

    with open_cluster(args.scheduler) as client, tqdm(total=len(jobs), desc=DESC) as bar:
        results = sweep.map_jobs(client, _case, jobs, bar.update)
    ranked = []
    for i, c in enumerate(candidates):
        cases = results[i * len(FRICTIONS) : (i + 1) * len(FRICTIONS)]
        passed = sum(ok for ok, _ in cases)
        worst = max((t if t is not None else 99.0) for _, t in cases)
        ranked.append((-passed, worst, c))
    ranked.sort(key=lambda r: (r[0], r[1]))
    print(
        f"objective: cases passed out of {len(FRICTIONS)} (frictions {FRICTIONS} N), "
        "then worst catch time"
    )
    for neg, worst, c in ranked[:10]:
        print(
            f"{-neg}/{len(FRICTIONS)}  worst catch {worst:5.2f} s  "
            + " ".join(f"--set {k}={v:g}" for k, v in c.items())
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
