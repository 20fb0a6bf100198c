"""The twin against a log: replay and k-step prediction errors."""

from __future__ import annotations

import pytest

from controller.params import Params
from twin.fitting.compare import (
    HORIZONS,
    THETA_GATE,
    X_GATE,
    X_HORIZON,
    compare,
    gate_failures,
    kstep_errors,
)
from twin.scenarios import run_scenario


def test_a_twin_predicts_its_own_log_to_the_quantisation_and_a_drifted_one_does_not():
    p = Params()
    _, log = run_scenario("chirp", p, 1)
    log = log.arrays()
    own, drifted = compare(log, p), compare(log, p.replace(cart_friction=1.46))
    # Its own log: the replay is the run (the counts are the only difference: half a count).
    assert own.replay_rmse["x"] < 0.5 * p.x_resolution * 2
    assert gate_failures(own, X_GATE, THETA_GATE) == []
    assert drifted.kstep[X_HORIZON]["x"] > 5 * own.kstep[X_HORIZON]["x"]
    assert gate_failures(drifted, X_GATE, THETA_GATE)


def test_the_short_horizon_predicts_best_and_a_longer_one_that_does_better_is_explained():
    """A drifted twin (friction 1.0 N against 0.95 N): 0.1 s ahead it predicts best. With dry
    friction the error need not grow with the horizon (the cart stops where the friction holds
    it): where 1 s ahead does better than 0.5 s ahead from the same starts, compare says why."""
    from twin.fitting.compare import horizon_note

    p = Params()
    grew = []
    for seed in (0, 1):
        _, log = run_scenario("chirp", p.replace(cart_friction=1.0), seed)
        c = compare(log.arrays(), p)
        e = [c.kstep[h]["x"] for h in HORIZONS]  # shortest first
        assert e[0] < e[1] and e[0] < e[2]
        assert (horizon_note(c) is None) == (e[0] < e[1] < e[2])
        grew.append(e[1] < e[2])
    assert grew == [False, True]  # both cases are met: the note is tested both ways
    # its own twin predicts it to within the re-anchoring's own error (quantised counts)
    own = compare(log.arrays(), p.replace(cart_friction=1.0)).kstep
    assert own[HORIZONS[1]]["x"] < 0.2 * e[1] and own[HORIZONS[2]]["x"] < 0.2 * e[2]


def test_a_log_shorter_than_the_horizon_is_a_clear_error():
    _, log = run_scenario("chirp", Params(), 0, duration=0.4)
    with pytest.raises(ValueError, match="shorter than"):
        kstep_errors(log.arrays(), Params(), 1.0)


def test_the_report_states_units_and_every_friction_and_drive_law(tmp_path):
    """The printed and the HTML replay RMSE carry units (mm, mrad), fixed-point; the page's
    parameter table has the Stribeck terms, the rack map and the reverse gain."""
    from twin.fitting.compare import report_html, rmse_text

    p = Params().replace(stribeck_friction=0.2, reverse_gain_ratio=0.9)
    _, log = run_scenario("chirp", p, 1, duration=3.0)
    c = compare(log.arrays(), p)
    text = rmse_text(c)
    assert [t.split()[0] for t in text] == ["x", "x_dot", "theta", "theta_dot"]
    assert text[0].endswith(" mm") and text[2].endswith(" mrad") and "e-" not in " ".join(text)
    png = tmp_path / "p.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n")
    page = report_html(c, p, png, "t", "ok")
    for name in (
        "stribeck_friction",
        "stribeck_velocity",
        "rack_friction_map",
        "reverse_gain_ratio",
    ):
        assert f"<td>{name}</td>" in page, name
    assert " mm</td>" in page


def test_a_log_that_hardly_moves_the_cart_is_warned_of():
    """A chirp of 0.8 V never breaks the 1.22 N friction (0.5 N of drive): the twin predicts
    the still cart perfectly, and the comparison says that this proves little."""
    from twin.fitting.compare import excitation_warning

    p = Params()
    _, still = run_scenario("chirp", p.replace(excitation_voltage=0.8), 1, duration=3.0)
    _, moving = run_scenario("chirp", p, 1, duration=3.0)
    warning = excitation_warning(compare(still.arrays(), p))
    assert warning is not None and "hardly excites" in warning and "chirp" in warning
    assert excitation_warning(compare(moving.arrays(), p)) is None


def test_an_excitation_logs_free_replay_is_gated_so_a_missed_rack_fails():
    """A rack with two tight spots (0.4 N and 0.3 N): a ramp log of it, compared with a twin
    that lacks them, passes the k-step gates (each window re-anchors to the measured state:
    3.8 mm at 0.5 s against 4 mm) but its free replay is 46 mm off, some 1450 floors, past
    the 50 at which commissioning fails a fit: FAIL. The rig's own twin passes. A balancing
    log's free replay, which diverges whatever the model, is not gated."""
    p = Params()
    spots = tuple(0.4 if k == 4 else 0.3 if k == 9 else 0.0 for k in range(13))
    truth = p.replace(rack_friction_map=spots)
    _, log = run_scenario("ramp", truth, 1)
    missed = compare(log.arrays(), p)
    # the k-step gate alone passes
    assert missed.open_loop and missed.kstep[X_HORIZON]["x"] < X_GATE
    (failed,) = gate_failures(missed, X_GATE, THETA_GATE)
    assert "free replay" in failed and missed.free_replay_floors() > 1000
    assert gate_failures(compare(log.arrays(), truth), X_GATE, THETA_GATE) == []
    _, hold = run_scenario("hold", p, 0, duration=10.0)
    balancing = compare(hold.arrays(), p.replace(cart_friction=1.2))
    assert not balancing.open_loop and balancing.free_replay_floors() > 100
    assert gate_failures(balancing, X_GATE, THETA_GATE) == []
