"""The command-line entry points, run as a user would run them."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hardware.protocol import BAUD
from tests.common import ROOT, run_script


def test_sim_open_loop_json_and_log(tmp_path):
    log = tmp_path / "free.csv"
    r = run_script(
        "scripts/sim.py",
        "--scenario",
        "free",
        "--init",
        "0,0,2.6,0",
        "--duration",
        "2",
        "--set",
        "cart_friction=0",
        "--log",
        str(log),
        "--json",
    )
    assert r.returncode == 0, r.stderr
    metrics = json.loads(r.stdout.strip().splitlines()[-1])
    assert {"max_abs_x", "endstop_hits", "theta_final"} <= set(metrics)
    assert metrics["endstop_hits"] == 0 and 0 < metrics["max_abs_x"] < 0.05
    assert len(log.read_text().splitlines()) == 1 + 100


@pytest.mark.parametrize(
    "args, words",
    [
        (["--set", "cart_mass=-1"], ["cart_mass", "-1", "out of range"]),
        (["--set", "bogus=1"], ["unknown parameter", "bogus"]),
        (["--set", "control_rate=33"], ["whole number of physics steps"]),
        (["--init", "0,0,zz,0"], ["--init", "four finite numbers"]),
        (["--params", "/nonexistent.toml"], ["does not exist"]),
    ],
)
def test_sim_bad_input_is_one_clear_line(args, words, tmp_path):
    log = tmp_path / "never.csv"
    r = run_script("scripts/sim.py", "--scenario", "free", "--log", str(log), *args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith("error:")
    for word in words:
        assert word in r.stderr
    assert not log.exists(), "a run with bad input must not start"


@pytest.fixture(scope="module")
def truncated_log(tmp_path_factory) -> str:
    """A log cut in the middle of a row, as when a run is killed while writing."""
    folder = tmp_path_factory.mktemp("cut")
    log = folder / "whole.csv"
    r = run_script(
        "scripts/sim.py", "--scenario", "release", "--duration", "1", "--log", str(log), "--no-plot"
    )
    assert r.returncode == 0, r.stderr
    cut = folder / "cut.csv"
    cut.write_bytes(log.read_bytes()[:3000])
    return str(cut)


def _file(tmp_path) -> str:
    f = tmp_path / "a-file"
    f.write_text("")
    return str(f)


#: (script and arguments, words the one-line error must contain); {f} is a regular file,
#: so {f}/x is a path that cannot be created, {cut} a log cut short in its last row.
BAD_INPUTS = [
    (["scripts/sim.py", "--init", "5,0,0,0"], ["--init", "beyond the end stops", "|x| <="]),
    (["scripts/emulate_rig.py", "--init", "5,0,0,0"], ["--init", "beyond the end stops"]),
    (["scripts/sim.py", "--log", "{f}/x.csv"], ["--log", "cannot be written"]),
    (["scripts/sim.py", "--plot", "{f}/x.png"], ["--plot", "cannot be written"]),
    (["scripts/sim.py", "--record", "{f}/x.html"], ["--record", "cannot be written"]),
    (["scripts/sim.py", "--duration", "0"], ["--duration", "positive"]),
    (["scripts/sim.py", "--set", "voltage_limit=1e9"], ["voltage_limit", "out of range", "40"]),
    (
        ["scripts/hardware.py", "--port", "/dev/ttyNOPE9", "--duration", "-1"],
        ["--duration -1", "positive"],
    ),
    (
        ["scripts/hardware.py", "--port", "/dev/ttyNOPE9", "--duration", "0"],
        ["--duration 0", "positive"],
    ),
    (["scripts/hardware.py", "--port", "/dev/ttyNOPE9", "--baud", "0"], ["--baud 0", str(BAUD)]),
    (
        ["scripts/hardware.py", "--port", "/dev/ttyNOPE9", "--log", "{f}/x.csv"],
        ["--log", "cannot be written"],
    ),
    (
        ["scripts/hardware.py", "--port", "/dev/ttyNOPE9", "--set", "voltage_limit=1e9"],
        ["voltage_limit", "out of range"],
    ),
    (["scripts/replay.py", "{cut}", "--record", "{f}.html"], ["cut short", "--drop-truncated"]),
    (["scripts/replay.py", "{cut}", "--viewer", "none"], ["cut short", "--drop-truncated"]),
    (["scripts/emulate_rig.py", "--faults", "reboot=soon"], ["reboot", "needs a number"]),
    # the emulated MCU applies commands on arrival: a latency there would do nothing
    (["scripts/emulate_rig.py", "--set", "latency=0.004"], ["no effect", "--faults delay="]),
    (["scripts/sim.py", "--set", "rack_friction_map=0.4"], ["one knot", "at least 2"]),
    (["scripts/tune_dither.py", "--grid", "ten"], ["AxW"]),
]


@pytest.mark.parametrize(
    "argv, words",
    BAD_INPUTS,
    ids=lambda v: (
        " ".join(v)[:60] if isinstance(v, list) and v and v[0].startswith("scripts") else ""
    ),
)
def test_bad_input_is_one_line_with_the_fix_and_no_traceback(argv, words, tmp_path, truncated_log):
    values = {"f": _file(tmp_path), "cut": truncated_log}
    r = run_script(*(a.format(**values) for a in argv), timeout=60)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), r.stderr
    for word in words:
        assert word in lines[0]
    assert not list(tmp_path.glob("**/x.*")), "nothing may be written for a bad input"
    assert "scenario" not in r.stdout, "the run must not have started"


def test_tune_dither_without_optuna_fails_before_the_grid(tmp_path):
    """--optimise needs optuna: without it the error comes at once, not after the sweep."""
    code = (
        "import sys, runpy; sys.modules['optuna'] = None; sys.path.insert(0, 'scripts'); "
        "sys.argv = ['scripts/tune_dither.py', '--grid', '2x2', '--optimise', '5', "
        f"'--out', {str(tmp_path)!r}]; runpy.run_path('scripts/tune_dither.py', "
        "run_name='__main__')"
    )
    r = run_script("-c", code, timeout=60)
    assert r.returncode == 2 and "optuna" in r.stderr and "Traceback" not in r.stderr
    assert "candidates" not in r.stdout, "the grid must not have run"
    assert not list(tmp_path.iterdir())


def _wait_for_library(pid: int, name: str, timeout: float = 60) -> bool:
    """True once process ``pid`` has loaded a shared library whose path contains ``name``
    (it is then deep in its start-up imports), False if it ended first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if name in Path(f"/proc/{pid}/maps").read_text():
                return True
        except OSError:
            return False
        time.sleep(0.005)
    return False


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs Linux /proc")
def test_ctrl_c_during_start_up_is_one_line():
    proc = subprocess.Popen(
        [sys.executable, "scripts/sim.py", "--no-plot"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert _wait_for_library(proc.pid, "mujoco")  # importing the physics engine
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Ctrl-C" in err
    assert len(err.strip().splitlines()) == 1


def test_every_scripts_help_describes_it_in_whole_sentences():
    """--help's description is the docstring's first paragraph (cli.parser_for), so it ends a
    sentence; its first line alone stopped mid-sentence in compare, bench and bench_sweep."""
    import ast
    from pathlib import Path

    sys_path = str(Path("scripts").resolve())
    import sys

    sys.path.insert(0, sys_path)
    try:
        from cli import description
    finally:
        sys.path.remove(sys_path)
    for path in sorted(Path("scripts").glob("*.py")):
        source = path.read_text()
        if path.name == "cli.py" or "parser" not in source:
            continue
        assert "parser_for(__doc__)" in source, path
        text = description(ast.get_docstring(ast.parse(source), clean=False))
        assert text.endswith((".", ")", "?")), (path, text)


def test_no_function_in_scripts_is_over_40_lines():
    """#21: the scripts stay thin; a study's logic lives in the library. A function's lines
    run from its ``def`` to its last line, docstring included."""
    import ast

    long = [
        f"{path.name}:{node.name} {node.end_lineno - node.lineno + 1} lines"
        for path in sorted((ROOT / "scripts").glob("*.py"))
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > 40
    ]
    assert long == []


def test_the_run_plot_has_a_row_for_every_mode():
    from controller.modes import MODES
    from twin.viewing.plots import MODE_LEVELS

    assert set(MODE_LEVELS) == set(MODES)


@pytest.mark.parametrize("script", ["scripts/sim.py", "scripts/hardware.py"])
def test_help_states_the_default_of_every_option_that_has_one(script):
    """cli.HelpFormatter: an option with a default says it; --scenario says what it chooses."""
    import re

    r = run_script(script, "--help", timeout=120)
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())
    assert re.search(r"--scenario \{[a-z,]+\} \w", text), "--scenario has no help"
    assert (
        "(default: hold)" in text or "(default: swingup)" in text or script.endswith("regress.py")
    )
    assert "seed" not in text or re.search(r"--seed SEED [^-]*default", text)


def _runnable_scripts() -> list[Path]:
    """Every script a user runs (a ``__main__`` and a parser), as ``python scripts/X.py``;
    scripts/rig_main.py is hardware.py's body."""
    return [
        p
        for p in sorted((ROOT / "scripts").glob("*.py"))
        if "__main__" in p.read_text() and p.name not in ("rig_main.py", "commands.py")
    ]


def test_every_option_of_every_script_has_help_that_states_its_default():
    """Read from each script's own parser (tests/parsers.py stops it where it parses): every
    option has help, and every option that takes a value and is not required says its default
    (cli.HelpFormatter adds it where a default exists; a default of None is said in words)."""
    scripts = [str(p.relative_to(ROOT)) for p in _runnable_scripts()]
    r = subprocess.run(
        [sys.executable, "-m", "tests.parsers", *scripts, "scripts/rig_main.py"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    found = json.loads(r.stdout)
    assert set(found) == {*scripts, "scripts/rig_main.py"}
    missing = [
        (script, o["options"][0], o["help"])
        for script, opts in found.items()
        for o in opts
        if not o["help"].strip()
        or (o["takes_value"] and not o["required"] and "default" not in o["help"].lower())
    ]
    assert missing == []
    assert sum(len(opts) for opts in found.values()) > 150  # the parsers were read, not empty
    # emulate_rig.py --faults names every fault the emulator knows
    from dataclasses import fields

    from hardware.emulator.faults import FaultPlan

    (faults,) = [o for o in found["scripts/emulate_rig.py"] if o["options"] == ["--faults"]]
    assert [f.name for f in fields(FaultPlan) if f.name not in faults["help"]] == []


def test_the_installed_commands_run_every_script_from_any_folder(tmp_path):
    """pip install -e . installs a console command for every script ([project.scripts]); each
    runs from a folder that is not the checkout, and its usage line names the command."""
    import sysconfig
    import tomllib

    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        from commands import COMMANDS
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    assert sorted(COMMANDS.values()) == sorted(p.name for p in _runnable_scripts())
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert declared == {
        name: f"cartpole_scripts.commands:{script[:-3]}" for name, script in COMMANDS.items()
    }
    bin_dir = Path(sysconfig.get_path("scripts"))
    absent = [name for name in COMMANDS if not (bin_dir / name).is_file()]
    assert absent == [], f"not installed in {bin_dir}: run pip install -e . (README)"
    procs = {
        name: subprocess.Popen(
            [str(bin_dir / name), "--help"], cwd=tmp_path, stdout=subprocess.PIPE, text=True
        )
        for name in COMMANDS
    }
    for name, proc in procs.items():
        out, _ = proc.communicate(timeout=300)
        assert proc.returncode == 0, name
        assert out.startswith(f"usage: {name} "), (name, out[:80])
    r = subprocess.run(
        [str(bin_dir / "cartpole-sim"), "--scenario", "hold", "--duration", "1", "--json"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["duration"] == pytest.approx(1.0)
    assert (tmp_path / "runs" / "hold.png").is_file()  # under the folder it ran from


def test_emulate_rig_refuses_a_firmware_that_is_not_an_avr_elf_in_one_line(tmp_path):
    """--firmware README.md gave avr-nm's CalledProcessError traceback; a host ELF (not the
    AVR's) is refused too, before simavr is asked to load it."""
    import shutil

    host_elf = tmp_path / "host.elf"
    shutil.copy(shutil.which("true") or "/bin/true", host_elf)
    for firmware in ("README.md", str(host_elf)):
        r = run_script("scripts/emulate_rig.py", "--firmware", firmware, timeout=60)
        assert r.returncode == 2, r.stderr
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
        assert "is not an AVR firmware ELF" in r.stderr and "make -C hardware/firmware" in r.stderr


def test_the_run_plot_draws_balancing_at_0_before_and_after_a_full_turn():
    """twin.viewing.plots.display_angle: a rod balanced, knocked over a whole turn and caught again
    (paper Fig. 9's kick) reads about 0 both times, with one break where it is caught in the
    next turn (it was drawn at 2 pi for the first 5 s); a rod swinging about hanging reads as a
    swing about pi, unbroken (not a square wave between -pi and pi)."""
    from twin.viewing.plots import display_angle

    t = np.linspace(0.0, 10.0, 501)
    turn = np.clip((t - 4.0) / 2.0, 0.0, 1.0) * -2.0 * np.pi  # a whole turn toward -X, 4-6 s
    theta = turn + 0.02 * np.sin(3 * t)
    balanced = (t < 4.0) | (t > 6.0)
    shown = display_angle(theta, balanced)
    assert np.isnan(shown).sum() == 1
    drawn = shown[~np.isnan(shown)]
    before, after = drawn[t < 4.0], drawn[len(drawn) - int((t > 6.0).sum()) :]
    assert np.abs(before).max() < 0.03 and np.abs(after).max() < 0.03
    hanging = np.pi + 2.5 * np.sin(2 * t)  # swings to 0.64 rad short of upright, both ways
    swing = display_angle(hanging, np.zeros(len(t), bool))
    assert not np.isnan(swing).any() and np.abs(np.diff(swing)).max() < 0.2
    assert swing.min() > 0.5 and swing.max() < 2 * np.pi - 0.5


def test_the_run_plot_marks_the_catch_and_names_its_lines(tmp_path, monkeypatch):
    """The switch angle, the rail ends and the brake zone are in legends; caught_at and the
    settle time are marked (as controller/metrics.py computes them); once settled, a panel of
    its own shows the balance in mrad."""
    import matplotlib.pyplot as plt

    from controller.params import Params
    from twin.viewing import plots
    from twin.scenarios import run_scenario

    metrics, log = run_scenario("swingup", Params(), 0)
    seen = {}
    monkeypatch.setattr(plots, "_save", lambda fig, axes, path: seen.setdefault("fig", fig))
    plots.plot_run(log.arrays(), Params(), tmp_path / "s.png", "swingup")
    fig = seen["fig"]
    labels = {
        text.get_text() for ax in fig.axes if ax.get_legend() for text in ax.get_legend().texts
    }
    assert {"rail ends", "brake zone", "switch angle ±0.4 rad"} <= labels
    assert f"caught at {metrics['caught_at']:.2f} s" in labels
    assert any(
        label.startswith("settled") and f"{metrics['settle_time']:.2f} s" in label
        for label in labels
    )
    (balance,) = [ax for ax in fig.axes if ax.get_ylabel() == "balance\nθ [mrad]"]
    (line,) = [
        ln for ln in balance.lines if len(ln.get_xdata()) > 2
    ]  # from the settle time on, in mrad: the hunting, not squashed
    assert line.get_xdata()[0] == pytest.approx(metrics["settle_time"])
    assert 10 < np.ptp(line.get_ydata()) < 200
    plt.close(fig)


def test_a_toml_profile_gives_a_runs_settings_and_the_command_line_overrides_it(tmp_path):
    """--config FILE.toml (cli.Parser): the run's settings as the command line would give
    them; an option on the command line wins; a wrong key or value is one clear error."""
    profile = tmp_path / "hold.toml"
    profile.write_text(
        f'scenario = "hold"\nduration = 2\nseed = 3\nlog = "{tmp_path / "p.csv"}"\n'
        'no-plot = true\njson = true\nset = ["cart_friction=0.9"]\n'
    )
    by_hand = run_script(
        "scripts/sim.py",
        *("--scenario", "hold", "--duration", "2", "--seed", "3", "--no-plot", "--json"),
        *("--set", "cart_friction=0.9", "--log", str(tmp_path / "h.csv")),
    )
    by_profile = run_script("scripts/sim.py", "--config", str(profile))
    assert by_hand.returncode == by_profile.returncode == 0, by_profile.stderr
    last = [json.loads(r.stdout.strip().splitlines()[-1]) for r in (by_hand, by_profile)]
    assert last[0] == last[1] and last[1]["duration"] == pytest.approx(2.0)
    assert (tmp_path / "p.csv").read_text() == (tmp_path / "h.csv").read_text()
    over = run_script("scripts/sim.py", "--config", str(profile), "--duration", "1")
    assert json.loads(over.stdout.strip().splitlines()[-1])["duration"] == pytest.approx(1.0)
    for text, says in (
        ('scenaro = "hold"', "has no option --scenaro (did you mean scenario?)"),
        ('duration = "abc"', "duration = 'abc' is not a valid value"),
        ('scenario = "fly"', "scenario = 'fly' is not one of"),
        ("no-plot = 1", "no-plot = 1 must be true or false"),
        ("set = 'cart_friction=1'", "must be a list"),
        ("duration = [", "not TOML"),
    ):
        profile.write_text(text + "\n")
        r = run_script("scripts/sim.py", "--config", str(profile))
        assert r.returncode == 2 and says in r.stderr, (text, r.stderr)
    # a required option (hardware.py --port) may come from the profile
    profile.write_text('port = "/dev/no-such-port"\n')
    r = run_script("scripts/hardware.py", "--config", str(profile))
    assert r.returncode != 0 and "cannot open serial port '/dev/no-such-port'" in r.stderr
