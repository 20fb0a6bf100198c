"""The meshcat viewer in a real browser: the live page shows the rig and animates, and the
exported HTML renders offline."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from controller.params import Params
from tests.browser import foreground_pixels, require_browser, screenshots
from tests.netcheck import descendants, is_loopback, listening
from tests.common import ROOT, run_script
from twin.viewing.viewer import RigScene

MIN_RIG_PIXELS = 1500


class Nothing:
    """A visualizer that draws nothing (the poses are computed, not sent)."""

    def __getitem__(self, key):
        return self

    def __getattr__(self, name):
        return lambda *a, **k: None


def test_scene_poses_follow_the_state():
    """The rod follows theta, the arrow follows u, and one lamp is lit."""
    scene = RigScene(Nothing(), Params())
    poses = scene.poses(0.1, 0.3, -12.0, "brake")
    rod = poses["cart/rod"][0]
    tip = rod @ np.array([0, 0, 0.6, 1.0])
    assert np.allclose(tip[[0, 2]], [0.6 * np.sin(0.3), 0.6 * np.cos(0.3)])
    arrow, scale = poses["cart/arrow"]
    assert scale[0] == 0.12 and arrow[0, 3] < 0  # 12 V toward -X
    lit = [k for k, (m, _) in poses.items() if "lamp" in k and m[2, 3] > 0]
    assert lit == ["cart/lamp/brake"]


def test_pinion_turns_by_minus_x_over_r():
    scene = RigScene(Nothing(), Params(), build=False)
    for x in (0.0, 0.005, -0.012):
        m = scene.poses(x, 0.0, 0.0, "lqr")["cart/pinion"][0]
        angle = np.arctan2(m[0, 2], m[0, 0])
        assert np.isclose(angle, -x / 0.01, atol=1e-9)


@pytest.mark.parametrize("rail_length", [0.972, 0.8])
def test_the_viewer_draws_the_models_stops_where_the_rack_ends(rail_length):
    """The scene is the compiled model's geoms: the stops' inner faces at +/-rail_length/2,
    the joint limit (x_limit with cart_length 0)."""
    scene = RigScene(Nothing(), Params(rail_length=rail_length), build=False)
    parts = scene.parts()
    for name, side in (("stop_left", -1), ("stop_right", 1)):
        shape, _, matrix = parts[f"rail/{name}/0"]
        inner = matrix[0, 3] - side * shape.lengths[0] / 2
        assert inner == pytest.approx(side * rail_length / 2, abs=1e-12)
    assert parts["rail/rack/0"][0].lengths[0] == pytest.approx(rail_length)
    assert scene.params.x_limit == pytest.approx(rail_length / 2)
    assert {p.split("/")[1] for p in parts if p.startswith("cart/")} >= {
        "rod",
        "pinion",
        "cart_body",
    }


def test_live_viewer_shows_the_rig_and_animates(tmp_path):
    require_browser()
    proc = subprocess.Popen(
        [
            sys.executable,
            "scripts/sim.py",
            "--viewer",
            "meshcat",
            "--scenario",
            "swingup",
            "--duration",
            "25",
            "--no-plot",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        url = None
        for line in proc.stdout:
            if line.startswith("viewer: "):
                url = line.split(" ", 1)[1].strip()
                break
        assert url and url.startswith("http://127.0.0.1:")
        sockets = listening(proc.pid)
        a, b = screenshots(url, [4.0, 5.0], tmp_path / "live")
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
    assert len(sockets) >= 2, sockets  # the web page and ZeroMQ
    assert all(is_loopback(s) for s in sockets), f"a server listens beyond loopback: {sockets}"
    assert "http://" not in out, "the URL is printed once"
    assert foreground_pixels(a) > MIN_RIG_PIXELS, "the viewer page shows no rig"
    assert np.abs(a - b).sum(axis=2).astype(bool).sum() > 200, "the run does not animate"


def test_exported_html_renders_offline(tmp_path):
    require_browser()
    html = tmp_path / "run.html"
    r = run_script(
        "scripts/sim.py",
        "--scenario",
        "kick",
        "--duration",
        "3",
        "--no-plot",
        "--record",
        str(html),
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    text = html.read_text()
    assert "http://" not in text.split("<script>", 1)[0]  # nothing fetched to start
    assert "MeshCat.Viewer" in text
    (shot,) = screenshots(html.as_uri(), [2.0], tmp_path / "html")
    assert foreground_pixels(shot) > MIN_RIG_PIXELS


def test_replay_exports_a_log_and_rejects_a_bad_one(tmp_path):
    log = tmp_path / "hold.csv"
    subprocess.run(
        [
            sys.executable,
            "scripts/sim.py",
            "--scenario",
            "hold",
            "--duration",
            "2",
            "--no-plot",
            "--log",
            str(log),
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
    )
    html = tmp_path / "hold.html"
    r = run_script("scripts/replay.py", str(log), "--record", str(html), timeout=120)
    assert r.returncode == 0, r.stderr
    assert html.stat().st_size > 100_000 and "set_animation" in html.read_text()
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    r = run_script("scripts/replay.py", str(bad), timeout=60)
    assert r.returncode == 2 and "is it a run log" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.xdist_group("realtime")
def test_hardware_viewer_with_shadow_runs_against_the_emulator(tmp_path):
    import json

    from tests.emulator_process import EmulatorProcess, excuse_miss, excuse_stop

    with EmulatorProcess("--init", "0,0,0.02,0") as emu:
        r = run_script(
            "scripts/hardware.py",
            "--port",
            emu.port,
            "--duration",
            "2",
            "--viewer",
            "meshcat",
            "--shadow",
            "--json",
            timeout=120,
        )
        emu.settle()
    assert "viewer: http://127.0.0.1:" in r.stdout
    if r.returncode != 0:
        excuse_stop(r, emu)
    # The shadow ran beside the viewer and predicted the emulator's twin (as without a viewer,
    # tests/test_hardware_realtime.py), and neither held up the periods after ARM.
    m = json.loads(r.stdout.strip().splitlines()[-1])
    within = m["shadow_x_error"] is not None and m["shadow_x_error"] < 0.02
    on_time = m["period_err_ms_first10"] < 20.0
    if not (within and on_time):
        excuse_miss(emu, f"shadow x error {m['shadow_x_error']}, {m['period_err_ms_first10']} ms")
    assert within and on_time, m


def test_recording_starts_no_server(tmp_path):
    """--record (sim.py, replay.py) writes the HTML from an in-process scene: no server
    process and no listening socket."""
    import os

    from controller.runlog import read_log
    from twin.viewing.viewer import export_html

    log = tmp_path / "release.csv"
    subprocess.run(
        [
            sys.executable,
            "scripts/sim.py",
            "--scenario",
            "release",
            "--duration",
            "1",
            "--no-plot",
            "--log",
            str(log),
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
    )
    before = set(listening(os.getpid())), set(descendants(os.getpid()))
    html = export_html(read_log(log), Params(), tmp_path / "r.html")
    assert set(listening(os.getpid())) == before[0], "a server was started"
    assert set(descendants(os.getpid())) <= before[1], "a server process was started"
    assert "MeshCat.Viewer" in html.read_text() and "set_animation" in html.read_text()
