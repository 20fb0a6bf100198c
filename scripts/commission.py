"""First run on a new rig: find it, check its signs, measure it, fit the twin to it.

    python scripts/commission.py --name lab1                  # finds the port
    python scripts/commission.py --port /dev/ttyUSB0 --name lab1
    python scripts/commission.py --name lab1 --refit rigs/lab1-chirp*.csv   # step 7 again

Steps, each PASS or FAIL with what to do; the first FAIL stops the run (motor at 0 V):
1. the port: the first serial port where an MCU answers with protocol v1.1;
2. the cart encoder: you push the cart toward +X, and it must count up;
3. the rod encoder: you tilt the rod's tip toward +X, and it must count down (from hanging);
4. the round trip of a request and its reply;
5. the motor: a +3 V pulse of 0.3 s (inside the rail braking) must move the cart toward +X;
   one the rack's friction holds is given again 1.5x louder, up to excitation_voltage;
6. the excitation: --chirps chirp runs with the rod hanging still (the run waits for it),
   logged under rigs/NAME-chirpK.csv, at least at the volts that moved the cart; a chirp
   that moves the cart less than 5 mm runs again 1.5x louder;
7. the fit: scripts/identify.py's fit of those logs (the Coulomb structure, and the whole
   menu when it misses), written to rigs/NAME.toml, which --params rigs/NAME.toml then gives
   every script. A best fit past 50 quantisation floors is a FAIL (the twin would not be this
   rig); past 3 it passes with the misfit warning on screen.
"""

from __future__ import annotations

from pathlib import Path

import one_blas_thread  # noqa: F401  (before numpy: see its docstring)

from cli import add_param_args, check_writable, parser_for, fail, params_from_args, run_main

from controller.loop import RunAborted
from controller.runlog import RunLog, read_log, run_context
from hardware import commissioning as steps
from hardware.protocol import BAUD
from hardware.serial_rig import RigFault, SerialRig
from twin.fitting.identify import DEFAULT_STRUCTURES, STRUCTURES


def main(argv: list[str] | None = None) -> int:
    parser = parser_for(__doc__)
    parser.add_argument("--port", help="serial device or pyserial URL (default: search)")
    parser.add_argument("--name", required=True, help="the rig's name: rigs/NAME.toml")
    parser.add_argument("--baud", type=int, default=BAUD, help="serial line rate, bit/s")
    parser.add_argument("--chirps", type=int, default=3, help="excitation runs (>= 2)")
    parser.add_argument(
        "--chirp-seconds", type=float, default=10.0, help="length of each excitation run, s"
    )
    parser.add_argument("--wait", type=float, default=15.0, help="s to wait for each hand step")
    parser.add_argument("--rigs", default="rigs", help="folder for the logs and the TOML")
    parser.add_argument(
        "--refit",
        nargs="+",
        metavar="LOG.csv",
        help="only step 7: fit these logs of an earlier commissioning (rigs/NAME-chirpK.csv) "
        "and write rigs/NAME.toml; no port is opened (default: the whole procedure)",
    )
    parser.add_argument(
        "--structures",
        nargs="+",
        choices=list(STRUCTURES),
        default=list(DEFAULT_STRUCTURES),
        help="the structures step 7 tries when Coulomb misses the logs (default: all but rack)",
    )
    add_param_args(parser)
    args = parser.parse_args(argv)
    return run_main(_run, args, "during commissioning; the motor is at 0 V")


def _say(text: str) -> None:
    print(text, flush=True)


def _check(step: steps.Step) -> None:
    _say(step.line())
    if not step.ok:
        fail(f"commissioning stopped at the {step.name} step: {step.fix}")


def _run(args) -> int:
    params = params_from_args(args)
    if args.refit:
        if len(args.refit) < 2:
            fail("--refit needs at least 2 logs (one validates)", code=2)
        out = Path(args.rigs) / f"{args.name}.toml"
        check_writable(str(out), "--name/--rigs")
        _fit([Path(p) for p in args.refit], params, out, args.structures)
        return 0
    if args.chirps < 2:
        fail(f"--chirps {args.chirps}: the fit needs at least 2 runs (one validates)", code=2)
    folder = Path(args.rigs)
    out = folder / f"{args.name}.toml"
    check_writable(str(out), "--name/--rigs")
    candidates = [args.port] if args.port else _serial_ports()
    found = steps.find_port(candidates, params, args.baud)
    _check(found)
    port = found.value
    try:
        with SerialRig(port, params, baud=args.baud) as rig:
            _check(steps.encoder_sign(rig, "x", lambda t: _say(f"-> {t}"), wait=args.wait))
            _check(steps.encoder_sign(rig, "theta", lambda t: _say(f"-> {t}"), wait=args.wait))
            _check(steps.round_trip(rig))
        with SerialRig(port, params, baud=args.baud) as rig:
            motor = steps.motor_sign(rig, params)
            _check(motor)
        # the chirps start where the pulse moved the cart: a rack that held 3 V holds them too
        moving = float(motor.value)
        chirps = params.replace(chirp_amplitude=max(params.chirp_amplitude, moving))
        logs = _record_chirps(port, chirps, args, folder)
    except (RigFault, RunAborted, OSError) as exc:
        fail(f"commissioning stopped: {exc}")
    _fit(logs, params, out, args.structures)
    return 0


def _serial_ports() -> list[str]:
    from serial.tools import list_ports

    return [p.device for p in list_ports.comports()]


def _record_chirps(port: str, params, args, folder: Path) -> list[Path]:
    """The excitation runs. A chirp that hardly moved the cart (commissioning.louder_chirp)
    runs again, louder, and so do the ones after it; one that cannot move it at the cap is a
    FAIL."""
    paths: list[Path] = []
    while len(paths) < args.chirps:
        k = len(paths)
        path, log = _excite_once_more_if_lost(port, params, args, k, folder)
        try:
            louder = steps.louder_chirp(log, params)
        except RuntimeError as exc:
            _say(f"[FAIL] chirp {k + 1}: {exc}")
            fail(f"commissioning stopped: {exc}")
        if louder is None:
            _say(f"[PASS] chirp {k + 1}: {len(log)} periods logged to {path}")
            paths.append(path)
            continue
        _say(
            f"[RETRY] chirp {k + 1}: the cart hardly moved at {params.chirp_amplitude:g} V; "
            f"running it again at {louder.chirp_amplitude:.3g} V (chirp_amplitude), as the "
            "chirps after it"
        )
        params = louder
    return paths


def _excite(port: str, params, args, k: int, folder: Path):
    """One chirp run with the rod hanging still first; its log's path and its log."""
    with SerialRig(port, params, baud=args.baud) as rig:
        _say(
            f"-> chirp {k + 1}/{args.chirps}: let the rod hang still; the cart will move "
            f"by itself for {args.chirp_seconds:g} s (at most {params.excitation_voltage:g} V)"
        )
        path = folder / f"{args.name}-chirp{k}.csv"
        log = RunLog(path, context=run_context(params, "chirp", k, **rig.context()))
        try:
            steps.excite(rig, params, args.chirp_seconds, k, log)
        except (RigFault, RunAborted):
            raise  # the line was lost: the caller runs the chirp once more
        except RuntimeError as exc:  # the rod did not come to rest
            fail(str(exc))
        finally:
            log.close()
    return path, log


def _excite_once_more_if_lost(port: str, params, args, k: int, folder: Path):
    """A chirp run; if the line was lost or the PC was late (a busy PC, a loose cable), the
    motor was safe-stopped: say so and run it once more."""
    try:
        return _excite(port, params, args, k, folder)
    except (RigFault, RunAborted) as exc:
        if "no valid reply" not in str(exc) and "WATCHDOG" not in str(exc):
            raise
        _say(
            f"[RETRY] chirp {k + 1}: the line was lost ({str(exc).split(' - ')[-1][:90]}); "
            "the motor was stopped; running it again"
        )
        return _excite(port, params, args, k, folder)


def _fit(paths: list[Path], params, out: Path, structures) -> None:
    """Step 7 (twin.fitting.identify.fit_menu): Coulomb, and the whole menu when it misses. The fit
    is written either way, then judged (:func:`_judge`)."""
    from twin.fitting.fit_report import choose, to_toml
    from twin.fitting.identify import RigLog, fit_menu, split

    def escalate(coulomb) -> None:
        _say(
            f"coulomb leaves {coulomb.validation_rms:.3f} counts, past the misfit gate: "
            "fitting the other structures"
        )

    try:
        logs = [RigLog.from_arrays(p.name, read_log(p)) for p in paths]
        train, validation = split(logs)
        fits = fit_menu(train, validation, params, escalate, structures)
    except (OSError, ValueError) as exc:
        fail(f"the fit failed: {exc}")
    result = choose(fits)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(to_toml(fits, result))
    _judge(result, logs, params, out)


def _judge(result, logs, params, out: Path) -> None:
    """The written fit's verdict: past FAIL_FLOORS quantisation floors a FAIL (exit 1) with
    what to try, past the misfit gate a PASS with the warning, else a PASS."""
    from twin.fitting.fit_report import FAIL_FLOORS, QUANTISATION_FLOOR, misfit, travel_warnings

    values = ", ".join(f"{n} {result.values[n]:.4g}" for n in result.names)
    summary = (
        f"fit ({result.structure}): {values}, latency {result.values['latency'] * 1e3:g} ms; "
        f"validation residual {result.validation_rms:.3f} counts"
    )
    if result.unidentified:
        _say(f"not identified by these logs: {'; '.join(result.unidentified)}")
    warning = misfit(result)
    if warning and result.validation_rms > FAIL_FLOORS * QUANTISATION_FLOOR:
        _say(f"[FAIL] {summary}")
        fail(f"{warning}. The fit is in {out} to look at; do not use it as this rig's twin")
    _say(f"[PASS] {summary}")
    if warning:  # under the fail bar: timing jitter, or a small law outside the menu
        _say(
            f"WARNING: {warning}. Below {FAIL_FLOORS:g}x it passes (a real-time line's timing "
            "jitter alone leaves up to ~30x); check the fit on a held-out log with "
            "scripts/compare.py"
        )
    for said in travel_warnings(logs, params):  # the fit rests on the other chirps
        _say(f"WARNING: {said}")
    _say(f"wrote {out}: use it with --params {out}")


if __name__ == "__main__":
    raise SystemExit(main())
