"""The installed console commands (``[project.scripts]`` in pyproject.toml): ``cartpole-sim``
runs scripts/sim.py exactly as ``python scripts/sim.py`` does, from any folder, with the same
arguments; likewise every other command of :data:`COMMANDS`.

A script runs with its own folder first on ``sys.path``, as Python runs a script file, so
that its ``import cli`` and the other scripts' imports resolve as they do from a checkout.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: Each console command and the script it runs.
COMMANDS = {
    "cartpole-sim": "sim.py",
    "cartpole-hardware": "hardware.py",
    "cartpole-emulate-rig": "emulate_rig.py",
    "cartpole-commission": "commission.py",
    "cartpole-identify": "identify.py",
    "cartpole-compare": "compare.py",
    "cartpole-interval-coverage": "interval_coverage.py",
    "cartpole-replay": "replay.py",
    "cartpole-regress": "regress.py",
    "cartpole-tune-dither": "tune_dither.py",
    "cartpole-robustness": "robustness.py",
    "cartpole-calibrate-friction": "calibrate_friction.py",
    "cartpole-sweep-swingup": "sweep_swingup.py",
    "cartpole-learn-cma": "learn_cma.py",
    "cartpole-bench": "bench.py",
    "cartpole-bench-env": "bench_env.py",
    "cartpole-bench-firmware": "bench_firmware.py",
    "cartpole-bench-loop": "bench_loop.py",
    "cartpole-bench-sweep": "bench_sweep.py",
}


def run(script: str) -> None:
    """Run scripts/``script`` as ``__main__`` with the command line's arguments; its exit
    status is the command's (SystemExit passes through)."""
    sys.path.insert(0, str(HERE))
    import cli  # the scripts' own: --help's usage names the command (runpy sets argv[0])

    cli.PROG = Path(sys.argv[0]).name
    runpy.run_path(str(HERE / script), run_name="__main__")


def _command(script: str):
    def main() -> None:
        run(script)

    main.__doc__ = f"The console command that runs scripts/{script}."
    return main


sim = _command("sim.py")
hardware = _command("hardware.py")
emulate_rig = _command("emulate_rig.py")
commission = _command("commission.py")
identify = _command("identify.py")
compare = _command("compare.py")
interval_coverage = _command("interval_coverage.py")
replay = _command("replay.py")
regress = _command("regress.py")
tune_dither = _command("tune_dither.py")
robustness = _command("robustness.py")
calibrate_friction = _command("calibrate_friction.py")
sweep_swingup = _command("sweep_swingup.py")
learn_cma = _command("learn_cma.py")
bench = _command("bench.py")
bench_env = _command("bench_env.py")
bench_firmware = _command("bench_firmware.py")
bench_loop = _command("bench_loop.py")
bench_sweep = _command("bench_sweep.py")
