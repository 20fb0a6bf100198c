"""Timing of the 50 Hz hardware loop against the emulator over a pty.

    python scripts/bench_loop.py [--seconds 20] [--viewer] [--scope]

Starts scripts/emulate_rig.py (rod near upright), runs the supervisor through SerialRig on
absolute deadlines, and prints the loop period p50 and its error p50/p99/max, the round-trip
p50/p99 of a state request, and the overruns.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from cli import add_param_args, parser_for, params_from_args
from controller.loop import run
from controller.pacing import RealTimePacer, enter_realtime, is_realtime, timing_stats  # noqa: E501
from controller.runlog import RunLog
from controller.supervisor import Supervisor
from hardware.serial_rig import SerialRig


def measure(params, seconds: float, observers=()) -> dict:
    """Run the loop against a fresh emulator; return the timing statistics."""
    emu = subprocess.Popen(
        [sys.executable, "scripts/emulate_rig.py", "--init", "0,0,0.02,0"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        port = emu.stdout.readline().split()[1]
        pacer = RealTimePacer(params.control_period)
        log = RunLog()
        with SerialRig(port, params) as rig:
            run(rig, Supervisor(params), seconds, params, log, pacer=pacer, observers=observers)
        stats = timing_stats(pacer.periods, log.column("rtt_ms"), params.control_period)
        return {**stats, "overruns": pacer.overruns, "periods": len(pacer.periods)}
    finally:
        emu.terminate()
        emu.wait(timeout=10)


def main(argv: list[str] | None = None) -> int:
    parser = parser_for(__doc__)
    parser.add_argument("--seconds", type=float, default=20.0, help="run length a case, s")
    parser.add_argument(
        "--viewer",
        action="store_true",
        help="also measure with the meshcat viewer and shadow twin attached",
    )
    parser.add_argument(
        "--no-realtime",
        action="store_true",
        help="measure the loop at normal priority (as hardware.py --no-realtime)",
    )
    parser.add_argument(
        "--scope",
        action="store_true",
        help="also measure with the live scope attached and its page open in headless "
        "Chromium (the page's own load on the machine included)",
    )
    add_param_args(parser)
    args = parser.parse_args(argv)
    params = params_from_args(args)
    if not args.no_realtime:
        for text in enter_realtime():
            print(f"warning: {text}", file=sys.stderr)
    print(f"loop scheduling: {'SCHED_FIFO' if is_realtime() else 'normal'}")
    runs = {"no viewer": measure(params, args.seconds)}
    if args.viewer:
        runs["meshcat viewer + shadow"] = measure(params, args.seconds, viewer_observers(params))
    if args.scope:
        runs["scope + its page"] = measure_with_scope(params, args.seconds)
    print(
        f"emulator over a pty, {args.seconds:g} s of {params.control_period * 1e3:.0f} ms "
        "periods (ms unless stated):"
    )
    names = list(runs)
    print(f"  {'':18s} " + " ".join(f"{n:>24s}" for n in names))
    for key in runs[names[0]]:
        print(f"  {key:18s} " + " ".join(f"{runs[n][key]:24.4g}" for n in names))
    return 0


#: A headless Chromium that opens the page at argv[1] and keeps it open argv[2] s.
PAGE = """
import sys, time, shutil
from playwright.sync_api import sync_playwright
with sync_playwright() as p:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    b = p.chromium.launch(executable_path=chromium, args=["--headless", "--no-sandbox",
                                                          "--disable-gpu"])
    page = b.new_page()
    page.goto(sys.argv[1])
    print("open", flush=True)
    time.sleep(float(sys.argv[2]))
    b.close()
"""


def _normal_priority() -> None:
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def measure_with_scope(params, seconds: float) -> dict:
    """The loop with the scope's observer, its server and a browser page on it (the browser
    at normal priority, as a user's would be)."""
    from twin.viewing.scope import start_scope

    scope = start_scope(params)
    page = subprocess.Popen(
        [sys.executable, "-c", PAGE, scope.url, str(seconds + 30)],
        stdout=subprocess.PIPE,
        text=True,
        preexec_fn=_normal_priority,
    )
    try:
        if page.stdout.readline().strip() != "open":
            raise RuntimeError("the scope's page did not open in headless Chromium")
        return measure(params, seconds, [scope])
    finally:
        page.terminate()
        page.wait(timeout=10)
        scope.stop()


def viewer_observers(params) -> list:
    """The same observers hardware.py --viewer meshcat --shadow adds to the loop."""
    from twin.fitting.shadow import ShadowTwin
    from twin.viewing.viewer import start_viewer

    shadow = ShadowTwin(params)
    _, viewer = start_viewer(params, shadow_rig=shadow)
    return [shadow, viewer]


if __name__ == "__main__":
    raise SystemExit(main())
