"""The regression runs: paired statistics over 30 seeds against the committed baselines
(twin/studies/regress.py, scripts/regress.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from controller.params import Params
from tests.common import run_script
from twin.studies import regress

P = Params()


def test_the_default_twin_reads_as_no_change_and_meets_the_papers_bars():
    """The twin is deterministic to the bit: the code and parameters of the baselines give a
    change of exactly 0 on every seed, which reads as no change, and no bar fails."""
    results = regress.evaluate(P)
    changes, regressions = regress.compare(results, regress.load_baselines())
    assert regressions == []
    assert len(changes) == len(regress.CLOSED_LOOP) * len(regress.THRESHOLDS)
    for c in changes:
        assert c.change == 0.0 and c.lo == c.hi == 0.0, c
        assert c.verdict in ("no change", "info")


def _hold(*extra: str):
    return run_script("scripts/regress.py", "--scenarios", "hold", *extra, timeout=300)


def _line(stdout: str, scenario: str, metric: str) -> list[str]:
    (line,) = [ln for ln in stdout.splitlines() if ln.split()[:2] == [scenario, metric]]
    return line.split()


def test_a_friction_4_percent_higher_is_flagged_worse_with_its_interval(tmp_path):
    plot = tmp_path / "r.png"
    r = _hold("--set", f"cart_friction={P.cart_friction * 1.04}", "--plot", str(plot))
    assert r.returncode == 1 and "REGRESSIONS" in r.stdout, r.stdout + r.stderr
    words = _line(r.stdout, "hold", "hunting_amplitude")
    lo, hi = float(words[5]), float(words[7])
    assert words[-1] == "worse" and 0.002 < lo < hi  # mm of hunting, all above the threshold
    assert "hold: hunting_amplitude worse by +" in r.stdout
    assert plot.stat().st_size > 10_000


def test_a_dither_20_percent_smaller_is_flagged_worse():
    r = _hold("--set", f"dither_amplitude={P.dither_amplitude * 0.8}", "--plot", "/dev/null")
    assert r.returncode == 1, r.stdout + r.stderr
    assert _line(r.stdout, "hold", "hunting_amplitude")[-1] == "worse"
    assert _line(r.stdout, "hold", "theta_pp")[-1] == "worse"


def test_a_friction_4_percent_lower_is_flagged_better():
    results = regress.evaluate(P.replace(cart_friction=P.cart_friction * 0.96), scenarios=["hold"])
    changes, regressions = regress.compare(results, regress.load_baselines())
    verdict = {c.metric: c for c in changes}
    assert verdict["hunting_amplitude"].verdict == "better"
    assert verdict["hunting_amplitude"].hi < -0.002
    assert not [c for c in changes if c.verdict == "worse"]
    # The paper's bars stay absolute: 6 cm of hunting is better control, and not the rig of
    # the paper (7..13 cm), which the bars say.
    assert regressions and all("paper" in line for line in regressions)


def test_the_interval_is_the_paired_t_interval():
    """Against scipy's own paired t-test (an implementation apart from twin/studies/regress.py)."""
    rng = np.random.default_rng(4)
    base = rng.normal(0.075, 0.003, 30)
    now = base + rng.normal(0.001, 0.002, 30)
    c = regress.paired("hold", "hunting_amplitude", now.tolist(), base.tolist())
    ci = stats.ttest_rel(now, base).confidence_interval(0.95)
    assert (c.lo, c.hi) == pytest.approx((ci.low, ci.high), rel=1e-12)
    assert c.change == pytest.approx(np.mean(now - base), rel=1e-12)


@pytest.mark.parametrize(
    "shift, spread, verdict",
    [
        (0.010, 0.001, "worse"),  # the whole interval above +2 mm
        (-0.010, 0.001, "better"),
        (0.0, 0.001, "no change"),  # the whole interval within +/-2 mm
        (0.0015, 0.004, "unclear"),  # the interval straddles the threshold
    ],
)
def test_the_verdict_follows_the_interval_and_the_threshold(shift, spread, verdict):
    rng = np.random.default_rng(1)
    base = rng.normal(0.075, 0.003, 30)
    d = rng.normal(0.0, 1.0, 30)
    now = base + shift + spread * (d - d.mean()) / d.std(ddof=1)  # mean shift, sd spread
    c = regress.paired("hold", "hunting_amplitude", now.tolist(), base.tolist())
    assert c.verdict == verdict, c


def test_a_run_never_caught_counts_as_the_whole_run_and_baselines_of_other_seeds_are_refused():
    c = regress.paired("swingup", "caught_at", [None] * 3, [5.0] * 3)
    assert c.now == 30.0 and c.verdict == "worse"  # swing-up's 30 s
    with pytest.raises(ValueError, match="seeds"):
        regress.compare({"hold": {}}, {"seeds": [0, 1], "scenarios": {}}, seeds=range(3))


def test_the_mcus_law_has_its_own_regression_runs_that_see_a_dither_change():
    """regress.py --loop mcu: the MCU's integer law closing the loop at its tick
    (twin/mcu_loop.py), against its own committed baselines (release: 10 s a seed): unchanged
    code and parameters read as no change to the bit, and a dither 20 % smaller makes its
    hunting worse (by about 3 cm, its interval clear of the threshold)."""
    base = regress.load_baselines(regress.BASELINES_MCU)
    same = regress.evaluate(P, scenarios=["release"], loop="mcu")
    changes, regressions = regress.compare(same, base, bars=False)
    assert regressions == [] and all(c.change == 0.0 for c in changes)
    less = P.replace(dither_amplitude=P.dither_amplitude * 0.8)
    changes, regressions = regress.compare(
        regress.evaluate(less, scenarios=["release"], loop="mcu"), base, bars=False
    )
    hunting = {c.metric: c for c in changes}["hunting_amplitude"]
    assert hunting.verdict == "worse" and 0.01 < hunting.lo < hunting.hi, hunting
    assert any("release: hunting_amplitude worse" in line for line in regressions)


def test_the_summary_line_counts_each_verdict_in_order():
    def change(verdict):
        return regress.Change("hold", "theta_pp", 0, 0, 0, 0, 0, 0.002, verdict, ())

    changes = [change(v) for v in ("worse", "no change", "no change", "info")]
    assert regress.summary(changes, 2, 30) == (
        "2 scenarios x 30 seeds: 1 worse, 0 better, 2 no change, 0 unclear, 1 info"
    )
