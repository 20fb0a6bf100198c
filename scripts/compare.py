"""The twin against a rig's log: replay, k-step prediction errors, plots, an HTML report, and
a gate that catches a drifted twin.

    python scripts/compare.py runs/rig_chirp.csv                      # the default twin
    python scripts/compare.py runs/rig_chirp.csv --params fit.toml    # the fitted twin
    python scripts/compare.py runs/rig_hold.csv --gate-x 0.004 --out runs/compare

It prints the replay's per-state RMSE and the prediction errors at each horizon ahead of
measured states (twin.fitting.compare.HORIZONS), writes OUT/NAME.png (measured against
simulated, as the paper's Fig. 8) and OUT/NAME.html (the table, the plot and the parameters),
and exits 1 when a prediction error passes its gate (--gate-x, --gate-theta), and on an
open-loop log (an excitation) when the free replay's x is not within FAIL_FLOORS quantisation
floors (twin.fitting.fit_report).
"""

from __future__ import annotations

from pathlib import Path

from cli import add_param_args, check_writable, parser_for, fail, params_from_args

from controller.runlog import read_log
from twin.fitting.compare import (
    HORIZONS,
    THETA_GATE,
    THETA_HORIZON,
    X_GATE,
    X_HORIZON,
    compare,
    excitation_warning,
    gate_failures,
    horizon_note,
    plot,
    report_html,
    rmse_text,
)


def _parser():
    parser = parser_for(__doc__)
    parser.add_argument("log", metavar="LOG.csv", help="a run log (hardware.py or sim.py)")
    parser.add_argument("--out", default="runs/compare", help="folder for the PNG and HTML")
    parser.add_argument(
        "--gate-x",
        type=float,
        default=X_GATE,
        metavar="M",
        help=f"largest RMS error of x predicted {X_HORIZON:g} s ahead, m",
    )
    parser.add_argument(
        "--gate-theta",
        type=float,
        default=THETA_GATE,
        metavar="RAD",
        help=f"largest RMS error of theta predicted {THETA_HORIZON:g} s ahead, rad",
    )
    add_param_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    params = params_from_args(args)
    name = Path(args.log).stem
    out = Path(args.out)
    check_writable(str(out / f"{name}.html"), "--out")
    try:
        log = read_log(args.log, drop_truncated=True)
        c = compare(log, params)
    except (OSError, ValueError) as exc:
        fail(f"cannot compare {args.log}: {exc}", code=2)
    failed = gate_failures(c, args.gate_x, args.gate_theta)
    verdict = "FAIL: " + "; ".join(failed) if failed else "ok: within the gates"
    _print_errors(args.log, c)
    png = plot(c, out / f"{name}.png", f"{name}: measured and twin")
    page = out / f"{name}.html"
    page.write_text(report_html(c, params, png, f"{name}: the twin against the log", verdict))
    print(f"plot: {png}; report: {page}")
    if warning := excitation_warning(c):
        print(f"WARNING: {warning}")
    print(verdict)
    return 1 if failed else 0


def _print_errors(path: str, c) -> None:
    """The replay's RMSE and the prediction errors at each horizon (x in mm, theta in rad)."""
    print(f"{path}: {len(c.t)} periods")
    print("replay RMSE: " + ", ".join(rmse_text(c)))
    for h in HORIZONS:
        e = c.kstep[h]
        print(
            f"predicted {h:g} s ahead: x {e['x'] * 1e3:.2f} mm RMS, theta {e['theta']:.4f} rad RMS"
        )
    if note := horizon_note(c):
        print(note)


if __name__ == "__main__":
    raise SystemExit(main())
