"""Sweeps on Dask distributed (twin/studies/sweep.py): a LocalCluster of 2 workers on 127.0.0.1
gives the same CSV as the in-process run, byte for byte; a study resumes; a killed worker loses
nothing; a wrong scheduler is one clear line."""

from __future__ import annotations

import os
import signal

import distributed
import pytest

from controller.params import Params
from controller.randomise import Randomisation
from tests.common import run_script
from twin.studies import robustness, sweep

P = Params()
RANGES = Randomisation((("cart_friction", 0.9, 1.5), ("motor_gain", 0.55, 0.7)))
STUDY = robustness.Study("swingup", ((), (("centred_gain", "1.0"),)), RANGES, 6, 0, 12.0, 2)


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        processes=True,
    ) as local:
        yield local


def _loopback(address: str) -> bool:
    return address.startswith(("tcp://127.0.0.1:", "http://127.0.0.1:"))


def test_the_clusters_listen_on_loopback_only(cluster, capfd):
    with sweep.cluster("local:2") as client:
        assert f"Dask dashboard: {client.dashboard_link}" in capfd.readouterr().err
        info = client.scheduler_info()
        assert _loopback(info["address"]) and len(info["workers"]) == 2
        assert all(_loopback(w) for w in info["workers"])
        assert _loopback(client.dashboard_link)
    assert _loopback(cluster.scheduler_address) and _loopback(cluster.dashboard_link)


def _tune(out, *extra):
    return run_script(
        "scripts/tune_dither.py",
        "--grid",
        "3x2",
        "--levels",
        "2",
        "--seeds",
        "1",
        "--duration",
        "5",
        "--no-kick",
        "--out",
        str(out),
        *extra,
        timeout=300,
    )


def test_a_dither_sweep_on_the_cluster_writes_the_same_csv(cluster, tmp_path):
    here, there = (
        _tune(tmp_path / "here"),
        _tune(tmp_path / "there", "--scheduler", cluster.scheduler_address),
    )
    assert here.returncode == 0 and there.returncode == 0, there.stderr
    a, b = (tmp_path / d / "dither.csv" for d in ("here", "there"))
    assert a.read_bytes() == b.read_bytes() and len(a.read_text().splitlines()) == 15


def test_a_study_on_the_cluster_gives_the_in_process_rows(cluster, tmp_path):
    here = robustness.run_study(STUDY, P, tmp_path / "here")
    with distributed.Client(cluster) as client:
        there = robustness.run_study(STUDY, P, tmp_path / "there", client)
    assert (tmp_path / "here/results.csv").read_bytes() == (
        tmp_path / "there/results.csv"
    ).read_bytes()
    assert len(here) == len(there) == 12
    assert robustness.summarise(STUDY, here) == robustness.summarise(STUDY, there)


def test_a_studys_default_ranges_and_settings_are_read_and_checked_before_it_runs():
    from controller.params import ParamError

    ranges = robustness.around(P, {"motor_gain": 0.1, "cart_friction": 0.3})
    assert ranges.ranges == (
        ("cart_friction", P.cart_friction * 0.7, P.cart_friction * 1.3),
        ("motor_gain", P.motor_gain * 0.9, P.motor_gain * 1.1),
    )
    settings = robustness.parse_settings(["", "dither_width=30, dither_amplitude=2"], P)
    assert settings == ((), (("dither_amplitude", "2"), ("dither_width", "30")))
    with pytest.raises(ParamError, match="nosuch"):
        robustness.parse_settings(["nosuch=1"], P)


def test_an_interrupted_study_resumes_and_keeps_what_finished(tmp_path):
    full = tmp_path / "full"
    robustness.run_study(STUDY, P, full)
    part = tmp_path / "part"
    part.mkdir()
    (part / "study.json").write_text(STUDY.to_json())
    lines = (full / "results.csv").read_text().splitlines(keepends=True)
    # an interruption: the first 5 rows written, the 6th cut in the middle
    (part / "results.csv").write_text("".join(lines[:6]) + lines[6][:20])
    chunks = []
    robustness.run_study(STUDY, P, part, progress=chunks.append)
    assert (part / "results.csv").read_bytes() == (full / "results.csv").read_bytes()
    # 2 chunks (4 rows) were complete and kept; the 3rd (cut) and the other 3 ran again
    assert chunks[0] == 2 and chunks[1:] == [1, 1, 1, 1]
    other = robustness.Study("swingup", ((),), RANGES, 6, 1, 12.0, 2)
    with pytest.raises(ValueError, match="another study"):
        robustness.run_study(other, P, part)


def test_killing_a_worker_mid_study_loses_no_result(tmp_path):
    study = robustness.Study("swingup", ((),), RANGES, 8, 0, 12.0, 1)  # 8 one-rig chunks
    expected = robustness.run_study(study, P, tmp_path / "here")
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
        ) as local,
        distributed.Client(local) as client,
    ):
        pids = client.run(os.getpid)
        victim = sorted(pids.values())[0]
        killed = []

        def kill_once(done):  # at the first finished chunk, the others in flight
            if done == 1 and not killed:
                os.kill(victim, signal.SIGKILL)
                killed.append(victim)

        got = robustness.run_study(study, P, tmp_path / "there", client, kill_once)
    assert killed and got == sorted(got, key=lambda r: int(r["draw"]))
    assert (tmp_path / "here/results.csv").read_bytes() == (
        tmp_path / "there/results.csv"
    ).read_bytes()
    assert len(expected) == 8


@pytest.mark.parametrize(
    "scheduler, words",
    [
        ("tcp://127.0.0.1:9", "no Dask scheduler answers at tcp://127.0.0.1:9"),
        ("lab-pc", "give tcp://HOST:8786"),
        ("local:abc", "give local:N with N a whole number of workers"),
    ],
)
def test_a_wrong_scheduler_is_one_clear_line(tmp_path, scheduler, words):
    r = _tune(tmp_path, "--scheduler", scheduler)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr


def test_calibrate_friction_on_the_cluster_prints_the_same_table(cluster):
    def calibrate(*extra):
        r = run_script(
            "scripts/calibrate_friction.py",
            "--frictions",
            "1.1",
            "1.3",
            "--seeds",
            "0",
            *extra,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr
        return r.stdout

    here = calibrate()
    assert "1.1" in here and here == calibrate("--scheduler", cluster.scheduler_address)
