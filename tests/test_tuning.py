"""Tuning: the sweep is reproducible, and the recommended compensation beats the paper's
setting robustly under the same scoring."""

from __future__ import annotations


from controller.params import Params
from tests.common import run_script
from twin.studies import tuning


def _tune(out, *extra):
    return run_script(
        "scripts/tune_dither.py",
        "--grid",
        "2x2",
        "--amplitude",
        "1",
        "3",
        "--width",
        "2",
        "50",
        "--duration",
        "2",
        "--levels",
        "2",
        "--seeds",
        "1",
        "--no-kick",
        "--seed",
        "5",
        "--out",
        str(out),
        *extra,
        timeout=300,
    )


def test_same_seed_same_sweep(tmp_path):
    a = _tune(tmp_path / "a")
    assert a.returncode == 0, a.stderr
    assert _tune(tmp_path / "b").returncode == 0
    csv_a = (tmp_path / "a" / "dither.csv").read_text()
    assert csv_a == (tmp_path / "b" / "dither.csv").read_text()
    assert len(csv_a.splitlines()) == 1 + 5 * 2  # (2x2 + paper) x 2 cases
    assert (tmp_path / "a" / "dither_heatmap.png").stat().st_size > 10_000
    rec = [line for line in a.stdout.splitlines() if line.startswith("recommendation:")]
    assert rec and "--set dither_amplitude=" in rec[0] and "--set dither_width=" in rec[0]
    assert "objective:" in a.stdout


def test_optimiser_option_runs(tmp_path):
    r = _tune(tmp_path, "--optimise", "5")
    assert r.returncode == 0, r.stderr
    assert "scored 10 candidates" in r.stdout


def test_bad_grid_is_a_clear_error(tmp_path):
    r = run_script("scripts/tune_dither.py", "--grid", "ten", timeout=60)
    assert r.returncode == 2 and "AxW" in r.stderr and "Traceback" not in r.stderr


def test_a_studys_cases_start_at_its_seed_and_its_progress_counts_every_batch():
    from controller.scenarios import get_scenario
    from twin.studies.batch import Case

    params = Params()
    plain = tuning.make_cases(params, 0.3, 2, 3, True)
    shifted = tuning.make_cases(params, 0.3, 2, 3, True, first_seed=5)
    assert shifted == [Case(c.scenario, c.friction, c.seed + 5) for c in plain]
    assert tuning.case_seconds(plain, 10.0) == {"hold": 10.0, "kick": get_scenario("kick").duration}
    one_pass = 500 + round(get_scenario("kick").duration * 50)  # 50 Hz
    # the paper's law: the grid (the paper's setting in it), then 25 trials in 3 batches
    assert tuning.progress_total(params, plain, 10.0, 25) == 4 * one_pass
    # another law: the paper's setting runs in a batch of its own, after the grid
    other = params.replace(compensation="feedforward")
    assert tuning.progress_total(other, plain, 10.0) == 2 * one_pass
    amps, widths = tuning.candidates(params, (0.0, 5.0), (1.0, 300.0), 2, 3)
    assert len(amps) == 7 and (amps[-1], widths[-1]) == tuning.PAPER
    assert len(tuning.candidates(other, (0.0, 5.0), (1.0, 300.0), 2, 3)[0]) == 6


def _robust_scores(compensation, candidates):
    params = tuning.scoring_params(Params(compensation=compensation))
    cases = tuning.make_cases(params, seeds=1)
    return tuning.score(params, *zip(*candidates), cases, hold_duration=40.0)


def test_recommended_dither_cuts_worst_case_hunting_to_a_third():
    """docs/tuning.md: the sweep's best paper-form setting against (1.5 V, 20), on the same
    friction spread, noise and latency, with kick cases too (shortened to 40 s holds)."""
    s = _robust_scores("dither", [tuning.PAPER, (2.78, 3.55)])
    assert not s.rejected.any()
    assert s.worst_hunting[1] <= s.worst_hunting[0] / 3, s.worst_hunting
    assert s.worst_hunting[0] > 0.12  # the paper's setting hunts badly
    assert s.mean_hunting[1] < s.mean_hunting[0] / 2


def test_each_batch_runs_its_own_scenarios_fallback():
    """hold's fallback (off) must not reach kick, whose rod swings through 0.4 rad and is
    caught again by the swing-up: the paper's setting survives the kick."""
    from twin.studies.batch import Case

    params = tuning.scoring_params(Params())
    scores = tuning.score(
        params, [tuning.PAPER[0]], [tuning.PAPER[1]], [Case("kick", params.cart_friction, 0)]
    )
    assert not scores.rejected[0]
    assert scores.results["kick"]["fell"][0, 0] is False


def test_the_sweep_gives_kick_its_own_fallback(tmp_path):
    """tune_dither scores kick with kick's settings, not hold's (fallback off would drop every
    kicked rod, and reject every candidate)."""
    r = run_script(
        "scripts/tune_dither.py",
        "--grid",
        "1x1",
        "--amplitude",
        "1.5",
        "1.5",
        "--width",
        "20",
        "20",
        "--duration",
        "2",
        "--levels",
        "1",
        "--seeds",
        "1",
        "--spread",
        "0",
        "--out",
        str(tmp_path),
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    paper = [line for line in r.stdout.splitlines() if line.startswith("paper eq. (13)")]
    assert paper and "falls 0" in paper[0] and "[ok]" in paper[0], r.stdout


def test_a_sweep_scores_the_mcus_law_at_its_own_rate():
    """tune_dither.py --loop mcu: twin.studies.tuning.score with the MCU's integer law closing the
    loop (twin/mcu_loop.py): each candidate's dither reaches the law's table, so the paper's
    dither and none score differently, and each score is that candidate's own run."""
    from twin import mcu_loop

    params = tuning.scoring_params(Params())
    case = tuning.Case("hold", params.cart_friction, 0)
    s = tuning.score(params, [1.5, 0.0], [20.0, 20.0], [case], hold_duration=10.0, loop="mcu")
    hunting = s.hold("hunting_amplitude")[:, 0]
    own = mcu_loop.run_scenario("hold", params.replace(dither_amplitude=0.0), 0, 10.0)
    assert hunting[1] == own["hunting_amplitude"]
    assert hunting[0] != hunting[1] and not s.rejected.any()


def test_the_heatmap_marks_the_papers_point_and_the_best_where_their_values_lie(
    tmp_path, monkeypatch
):
    """Amplitudes linear and widths logarithmic (tuning.grid): the paper's (1.5 V, 20) sits
    0.9 of a cell up from 0 V on a 0..5 V grid of 4, and log(20)/log(300) x 3 cells across a
    1..300 grid of 4; the title names the hold cases and all cases."""
    import matplotlib.figure
    import pytest
    import numpy as np

    from twin.studies.tuning import Scores, grid, heatmap

    amps, widths = grid((0.0, 5.0), (1.0, 300.0), 4, 4)
    n = len(amps)
    hunting = np.linspace(0.05, 0.2, n)[:, None]  # one hold case
    hold = {
        "hunting_amplitude": hunting,
        "fell": np.zeros((n, 1)),
        "endstop_hits": np.zeros((n, 1)),
    }
    scores = Scores(amps, widths, [], {"hold": hold}, {})
    kept = []
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, *a, **k: kept.append(fig))
    title = "dither: worst-case hunting over the 12 hold cases (16 cases in all)"
    heatmap(scores, 4, 4, tmp_path / "h.png", title, {"paper": (1.5, 20.0), "best": (5.0, 1.0)})
    (ax, _colorbar) = kept[0].axes
    points = {line.get_label(): (line.get_xdata()[0], line.get_ydata()[0]) for line in ax.lines}
    assert points["paper"] == pytest.approx((3 * np.log(20) / np.log(300), 0.9))
    assert points["best"] == pytest.approx((0.0, 3.0))
    assert ax.get_title().replace("\n", " ") == title


def test_the_scoring_noise_is_half_a_count_in_si():
    """Half a count of each encoder (controller.encoder's metres and radians)."""
    from controller.encoder import theta_radians, x_metres

    p = Params()
    noisy = tuning.scoring_params(p)
    assert noisy.x_noise == 0.5 * p.x_resolution == x_metres(0.5, p)
    assert noisy.theta_noise == 0.5 * p.theta_resolution == theta_radians(0.5, p)
