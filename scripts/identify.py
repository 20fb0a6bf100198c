"""Fit the twin's drive and friction to rig logs: counts, MCU time and applied volts only.

    python scripts/identify.py runs/chirp0.csv runs/chirp1.csv runs/chirp2.csv --out fit.toml
    python scripts/identify.py runs/rig_chirp.csv --structures coulomb deadband --out fit.toml
    python scripts/sim.py --params fit.toml           # the fitted twin, in every script

Logs come from open-loop excitation with the rod hanging, on the twin or on the rig: `chirp`
(the drive, the sliding and static friction, the rod), `pulses` (their coasts tell a drive dead
band from the rack's friction) and `ramp` (the breakaway). Fit them jointly. Each model
structure is fitted on the training logs and scored on the validation logs (every third log; a
single log is cut 70/30 in time). Of the structures whose validation residual is within 2 % of
the least, the one with the fewest parameters is written as flat ``key = value`` TOML, keys as
in controller/params.py, with each value's 95 % interval as a comment. Each log's start,
known only to within a count, is fitted with it. The residual is in encoder counts: 0.29
counts RMS is perfect quantisation, sqrt(0.29^2 + noise^2) with sensor noise. ``--rod`` also
fits the rod's mass and length.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cli import (
    add_param_args,
    check_writable,
    fail,
    normal_interrupts,
    params_from_args,
    parser_for,
    quiet_startup_interrupts,
    run_main,
)

quiet_startup_interrupts("nothing was fitted or written")

from controller.runlog import read_log
from twin.fitting.fit_report import (
    PARSIMONY,
    QUANTISATION_FLOOR,
    choose,
    misfit,
    table,
    to_toml,
    travel_warnings,
)
from twin.fitting.identify import DEFAULT_STRUCTURES, STRUCTURES, RigLog, fit, split
from twin.fitting.logs import STILL_COUNTS, moved


def _parser():
    parser = parser_for(__doc__)
    parser.add_argument("logs", nargs="+", metavar="LOG.csv", help="run logs (sim.py/hardware.py)")
    parser.add_argument("--out", metavar="FIT.toml", required=True, help="where the fit goes")
    parser.add_argument(
        "--structures",
        nargs="+",
        choices=list(STRUCTURES),
        default=list(DEFAULT_STRUCTURES),
        help="model structures to fit and compare (default: all but rack, the friction map "
        "along the rail: it costs a fit per knot and needs logs that travel the rail, ramp)",
    )
    parser.add_argument(
        "--rod",
        action="store_true",
        help="also fit rod_mass and rod_length (the logs must swing the rod: chirps do)",
    )
    parser.add_argument(
        "--no-plots",
        action="store_true",
        help="write no PNG (by default one a log beside FIT.toml: FIT-LOG.png, the measured "
        "and fitted x and theta, the volts, and the residual against t and against x)",
    )
    add_param_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return run_main(_run, args, "before the fits began; nothing was written")


def _run(args) -> int:
    params = params_from_args(args)
    check_writable(args.out, "--out")
    logs = _read_logs(args.logs)
    train, validation = split(logs)
    t0 = time.perf_counter()
    fits = _fit_all(train, validation, params, args)
    wall = time.perf_counter() - t0
    best = choose(fits)
    written = False
    try:
        _print_fits(logs, train, validation, fits, best, params)
        Path(args.out).write_text(to_toml(fits, best))
        written = True
        if not args.no_plots:
            for png in _plots(logs, best, params, Path(args.out)):
                print(f"wrote {png}")
        print(
            f"best: {best.structure} (the fewest parameters within {PARSIMONY:.0%} of the "
            f"least validation residual); wrote {args.out} ({wall:.1f} s)"
        )
    except KeyboardInterrupt:
        print()
        kept = f"the fits are in {args.out}" if written else "nothing was written"
        fail(f"interrupted by Ctrl-C after the fits, best {best.structure}; {kept}", 130)
    return 0


def _read_logs(paths: list[str]) -> list[RigLog]:
    """The logs, each named by its file; one that cannot be read or used exits 2."""
    logs = []
    for path in paths:
        try:
            logs.append(RigLog.from_arrays(Path(path).name, read_log(path)))
        except (OSError, ValueError) as exc:
            fail(f"cannot use {path}: {exc}", code=2)
    return logs


def _print_fits(logs, train, validation, fits, best, params) -> None:
    """Which logs trained and validated, the table of fits, and the warnings."""
    print(
        f"{len(logs)} logs: train {[log.name for log in train]}, validation "
        f"{[log.name for log in validation] or 'the last 30 % of the log'}"
    )
    if still := [log.name for log in logs if not moved(log)]:
        print(
            f"left out: {still}: the cart never moved more than {STILL_COUNTS} counts, so they "
            "say only that the breakaway was not reached"
        )
    print(table(fits))
    print(f"residuals in counts; the quantisation floor is {QUANTISATION_FLOOR:.3f}")
    if best.unidentified:
        print(f"not identified by these logs: {'; '.join(best.unidentified)}")
    if warning := misfit(best):
        print(f"WARNING: {warning}")
    for warning in travel_warnings(logs, params):  # the fit rests on the other logs
        print(f"WARNING: {warning}")


def _fit_all(train, validation, params, args) -> list:
    """Each structure's fit, in turn, with a line of progress each. Ctrl-C is one line, exit
    130, and keeps the fits that finished: their TOML goes to --out, marked as interrupted."""
    normal_interrupts()
    fits = []
    for k, structure in enumerate(args.structures):
        try:  # the progress lines too: a Ctrl-C lands in them as well
            of = f"({k + 1} of {len(args.structures)})"
            print(f"fitting {structure} {of} ...", end="", flush=True)
            start = time.perf_counter()
            fits.append(fit(train, validation, params, structure, rod=args.rod))
            print(
                f" {time.perf_counter() - start:.1f} s, validation {fits[-1].validation_rms:.3f} "
                "counts",
                flush=True,
            )
        except ValueError as exc:
            print()
            fail(str(exc), code=1)
        except KeyboardInterrupt:
            print()
            if not fits:
                fail(f"interrupted by Ctrl-C while fitting {structure}; nothing was written", 130)
            best = choose(fits)
            note = f"# interrupted by Ctrl-C while fitting {structure}: not every structure ran\n"
            Path(args.out).write_text(note + to_toml(fits, best))
            done = ", ".join(f.structure for f in fits)
            fail(
                f"interrupted by Ctrl-C while fitting {structure}; the finished fits ({done}) "
                f"are in {args.out}, best {best.structure}",
                130,
            )
    return fits


def _plots(logs, best, params, out: Path) -> list[Path]:
    """One PNG a log: the best fit's twin replaying its volts (its start fitted, as a
    validation log's), beside what the log measured."""
    from twin.fitting.identify import fit_offsets, simulate
    from twin.viewing.plots import plot_fit

    fitted = best.params(params)
    paths = []
    for log, offset in zip(logs, fit_offsets(logs, fitted)):
        replay = simulate(log, fitted, offset)
        rms = float(
            np.sqrt(
                np.mean(
                    np.square(
                        np.concatenate([replay[0] - log.x_counts, replay[1] - log.theta_counts])
                    )
                )
            )
        )
        title = f"{best.structure} fit: {rms:.2f} counts RMS on this log"
        png = out.with_name(f"{out.stem}-{Path(log.name).stem}.png")
        paths.append(
            plot_fit(
                log.name, log.t, (log.x_counts, log.theta_counts), replay, log.u, fitted, png, title
            )
        )
    return paths


if __name__ == "__main__":
    raise SystemExit(main())
