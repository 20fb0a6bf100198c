"""Identification from logs: a twin with parameters unknown to the fit made the logs (noise on,
true-state columns blanked); the fit recovers them, and picks the right friction structure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import encoder
from controller.overrides import load_params
from controller.params import Params
from controller.runlog import RunLog
from tests.common import run_script
from twin.fitting.fit_report import QUANTISATION_FLOOR, Fit, choose, misfit, to_toml
from twin.fitting.identify import ROD, STRUCTURES, RigLog, fit, fit_bounds, split
from twin.scenarios import run_scenario

HIDDEN = dict(motor_gain=0.58, motor_damping=3.1, cart_friction=0.95, latency=0.006)
#: A rod other than the paper's (0.06 kg, 0.6 m), for ``--rod``.
HIDDEN_ROD = dict(rod_mass=0.07, rod_length=0.55)


def _logs(tmp_path, truth: Params, seeds=(0, 1, 2)) -> list:
    """Chirp logs of ``truth`` as a rig writes them: the true-state columns are NaN."""
    paths = []
    for seed in seeds:
        path = tmp_path / f"chirp{seed}.csv"
        log = RunLog(path)
        run_scenario("chirp", truth, seed, log=log)
        log.close()
        lines = path.read_text().splitlines()
        header = lines[0].split(",")
        blank = [header.index(c) for c in ("x", "x_dot", "theta", "theta_dot")]
        rows = [line.split(",") for line in lines[1:]]
        for row in rows:
            for i in blank:
                row[i] = ""
        path.write_text("\n".join([lines[0], *(",".join(r) for r in rows)]) + "\n")
        paths.append(path)
    return paths


def test_identify_recovers_the_hidden_drive_friction_and_rod(tmp_path):
    p = Params()
    truth = p.replace(
        **HIDDEN,
        **HIDDEN_ROD,
        x_noise=0.5 * p.x_resolution,
        theta_noise=0.5 * p.theta_resolution,
    )
    # the scenario's 10 s chirps, not less: the validation residual's bar below is tight on
    # the low side (0.95 of that floor). Over seeds 0-2, 3-5 and 6-8 it was 0.987, 1.030, 0.994
    # at 10 s, 0.966, 0.968, 1.007 at 8 s and 0.944 (a fail), 1.014, 0.993 at 6 s
    paths = _logs(tmp_path, truth)
    out = tmp_path / "fit.toml"
    r = run_script(
        "scripts/identify.py",
        *map(str, paths),
        "--structures",
        "coulomb",
        "--rod",
        "--out",
        str(out),
        timeout=600,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    fitted = load_params(out)  # --params FIT.toml works in every script
    for name, value in {**HIDDEN, **HIDDEN_ROD}.items():
        assert getattr(fitted, name) == pytest.approx(value, rel=0.03), name
    assert fitted.latency == HIDDEN["latency"]
    text = out.read_text()
    assert "# +/-" in text and "chirp0.csv" in text  # trained on chirp0 and 1, validated on 2
    for k in range(3):  # a picture a log: measured and fitted, the residual in t and in x
        png = tmp_path / f"fit-chirp{k}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"wrote {png}" in r.stdout
    # The residual is at the floor of what the logs can show: quantisation and 0.5 counts of
    # sensor noise, sqrt(1/12 + 0.25) = 0.577 counts.
    floor = math.sqrt(QUANTISATION_FLOOR**2 + 0.25)
    rms = float(text.split("validation ")[1].split(" counts")[0])
    assert floor * 0.95 < rms < floor * 1.2

    # The drift gate: against the default twin this rig's log fails; with the fit it passes.
    def gate(*extra):
        return run_script(
            "scripts/compare.py", str(paths[2]), "--out", str(tmp_path), *extra, timeout=300
        )

    drifted, fitted_run = gate(), gate("--params", str(out))
    assert drifted.returncode == 1 and "FAIL" in drifted.stdout, drifted.stdout + drifted.stderr
    assert fitted_run.returncode == 0, fitted_run.stdout + fitted_run.stderr
    page = (tmp_path / "chirp2.html").read_text()
    assert "data:image/png;base64," in page and "motor_gain" in page


@pytest.mark.parametrize(
    "structure, changes, excitation, seconds",
    [
        # 6 s chirps identify these as 10 s ones do, within the same bars (hinge: every term
        # within 0.4 % either way; Stribeck: within 2.4 % against 0.3 %), in a third of the time
        ("hinge", {"rod_damping": 0.002}, "chirp", 6.0),
        # a chirp cannot tell a dead band from more friction (the fit slides along
        # F_c + C1 band); the coasts at 0 V of the pulses can. 8 s of pulses identify it as
        # 10 s do: over seeds 0-2, 3-5 and 6-8 the largest error of the four terms is 0.41,
        # 0.45 and 0.25 % (10 s: 0.59, 0.80, 0.18 %), Coulomb misses by 7.5, 7.6 and 4.9
        # floors (7.8, 7.0, 5.5), and the latency is the truth each time; in 4/5 of the time
        ("deadband", {"drive_deadband": 0.8}, "pulses", 8.0),
        ("stribeck", {"stribeck_friction": 0.6, "stribeck_velocity": 0.02}, "chirp", 6.0),
        # a drive that pushes toward -X with 0.78 of its +X gain: Coulomb misses it by ~1000
        # floors (and gave nonsense before the structure existed)
        ("direction", {"reverse_gain_ratio": 0.78}, "chirp", 6.0),
    ],
)
def test_the_structure_that_made_the_log_fits_it_best(structure, changes, excitation, seconds):
    """Logs of a twin with the structure (noise off); each log's start is a sub-count state
    the fit does not know. The structure fits best, within 1.5x the quantisation floor,
    recovers its own term within 5 %, and the plain Coulomb structure misses the floor."""
    truth = Params().replace(**HIDDEN, **changes)
    logs = []
    for seed in (0, 1, 2):
        _, log = run_scenario(excitation, truth, seed, duration=seconds)
        logs.append(RigLog.from_arrays(f"{excitation}{seed}", log.arrays()))
    train, validation = split(logs)
    right = fit(train, validation, Params(), structure)
    wrong = fit(train, validation, Params(), "coulomb")
    assert right.validation_rms < wrong.validation_rms
    assert choose([wrong, right]) is right  # what identify.py writes
    assert right.validation_rms <= 1.5 * QUANTISATION_FLOOR
    assert wrong.validation_rms > 1.5 * QUANTISATION_FLOOR
    for name, value in {**changes, **HIDDEN}.items():
        assert right.values[name] == pytest.approx(value, rel=0.05), name
    if structure == "direction":  # the gains within 3 % (they land within 0.2 %)
        for name in ("motor_gain", "reverse_gain_ratio"):
            assert right.values[name] == pytest.approx(getattr(truth, name), rel=0.03), name
    # the latency has an interval (the cost's profile over the grid), and it covers the truth
    half = right.intervals["latency"]
    assert 0 < half <= 0.005 and abs(right.values["latency"] - HIDDEN["latency"]) <= half


#: A rack whose friction varies along the rail (N, 7 knots 16 cm apart, added to 0.95 N).
HIDDEN_MAP = (0.1, -0.15, 0.05, 0.25, -0.1, 0.2, 0.0)


def test_a_rack_whose_friction_varies_along_the_rail_is_fitted_by_the_rack_structure(tmp_path):
    """Ramp logs (the cart travels -4 to +20 cm) of a twin with a hidden map of the rack's
    friction: Coulomb misses by hundreds of floors; the ``rack`` structure (as many knots as
    the base map has) fits to the floor, its level within 2 % everywhere the cart went, C1
    and C2 within 3 %, and it is chosen."""
    truth = Params().replace(**HIDDEN, rack_friction_map=HIDDEN_MAP)
    logs = []
    for seed in (0, 1, 2):
        _, log = run_scenario("ramp", truth, seed, duration=10.0)
        logs.append(RigLog.from_arrays(f"ramp{seed}", log.arrays()))
    train, validation = split(logs)
    base = Params().replace(rack_friction_map=(0.0,) * len(HIDDEN_MAP))  # the knots to fit
    rack = fit(train, validation, base, "rack")
    coulomb = fit(train, validation, base, "coulomb")
    assert choose([coulomb, rack]) is rack
    assert coulomb.validation_rms > 100 * QUANTISATION_FLOOR
    assert rack.validation_rms <= 1.5 * QUANTISATION_FLOOR
    fitted = rack.params(Params())
    for name in ("motor_gain", "motor_damping"):
        assert getattr(fitted, name) == pytest.approx(HIDDEN[name], rel=0.03), name
    assert fitted.latency == HIDDEN["latency"]

    def level(p, x):  # the written form: cart_friction + the map, linear between knots
        return p.cart_friction + np.interp(
            x, np.linspace(-p.x_limit, p.x_limit, len(p.rack_friction_map)), p.rack_friction_map
        )

    went = np.concatenate([g.x_counts for g in logs]) * truth.x_resolution
    xs = np.linspace(went.min(), went.max(), 50)
    assert went.max() - went.min() > 0.2
    np.testing.assert_allclose(level(fitted, xs), level(truth, xs), rtol=0.02)
    # the TOML identify.py writes gives every script the same twin (--params FIT.toml)
    out = tmp_path / "fit.toml"
    out.write_text(to_toml([coulomb, rack], rack))
    assert load_params(out) == fitted.replace(latency=rack.values["latency"])


def test_a_latency_at_the_end_of_the_grid_is_flagged():
    """A rig whose command delay is a whole period (20 ms, the grid's last point): the fit's
    least cost sits on the end of the grid, where the truth could lie beyond, and says so."""
    truth = Params().replace(**{**HIDDEN, "latency": 0.02})
    logs = []
    for seed in (0, 1, 2):
        _, log = run_scenario("chirp", truth, seed, duration=4.0)
        logs.append(RigLog.from_arrays(f"chirp{seed}", log.arrays()))
    result = fit(*split(logs), Params(), "coulomb")
    assert result.values["latency"] == 0.02
    assert any("latency (at the end of its grid, 20 ms" in u for u in result.unidentified)


def test_a_log_without_motion_is_a_clear_error(tmp_path):
    _, log = run_scenario("free", Params(), 0, duration=2.0)
    with pytest.raises(ValueError, match="excite the rig"):
        fit([RigLog.from_arrays("free", log.arrays())], [], Params())


def test_identify_rejects_a_file_that_is_not_a_log(tmp_path):
    bad = tmp_path / "notes.csv"
    bad.write_text("a,b\n1,2\n")
    r = run_script("scripts/identify.py", str(bad), "--out", str(tmp_path / "f.toml"), timeout=60)
    assert r.returncode == 2 and "notes.csv" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "f.toml").exists()


def test_every_fit_bound_is_a_value_the_parameters_accept():
    """The fit stays inside each parameter's range (a fit that wandered past one stopped
    identify.py with a ParamError), and a Stribeck velocity no slower than 1 mm/s."""
    names = sorted({n for names in STRUCTURES.values() for n in names} | set(ROD))
    lower, upper = fit_bounds(names)
    for name, lo, hi in zip(names, lower, upper):
        knots = name == "rack_friction_map"  # each knot of the map within the bounds
        Params().replace(**{name: (float(lo),) * 2 if knots else float(lo)})
        if math.isfinite(hi):
            Params().replace(**{name: (float(hi),) * 2 if knots else float(hi)})
    assert dict(zip(names, lower))["stribeck_velocity"] == 1e-3


def test_a_richer_structure_must_beat_the_simpler_by_more_than_two_percent():
    """An extra term that fits noise (a dead band of 1e-6 V that lowers the residual 1 %) does
    not win; one that lowers it 5 % does."""

    def made(structure, rms):
        names = STRUCTURES[structure]
        return Fit(structure, names, {}, {}, np.eye(len(names)), rms, rms)

    coulomb = made("coulomb", 0.598)
    assert choose([coulomb, made("deadband", 0.591)]) is coulomb
    better = made("deadband", 0.568)
    assert choose([coulomb, better]) is better


def test_a_fit_far_above_the_floor_is_called_a_misfit_with_what_to_try():
    names = STRUCTURES["stribeck"]
    fitted = Fit("stribeck", names, {}, {}, np.eye(len(names)), 0.6, 0.6)
    assert misfit(fitted) is None  # 0.5 counts of sensor noise: 2 floors
    # logs of a 0.55 m rod fitted as a 0.6 m one leave 28 counts (see the closing note)
    wrong_rod = Fit("stribeck", names, {}, {}, np.eye(len(names)), 33.0, 28.3)
    message = misfit(wrong_rod)
    assert "98x the quantisation floor" in message and "--rod" in message


def _replay_on_simrig(log: RigLog, params: Params, init) -> tuple[np.ndarray, np.ndarray]:
    """The twin's SimRig fed ``log``'s volts on its time base, written out: each command acts
    from its sample's time plus the latency until the next one does."""
    from twin.simrig import SimRig

    rig = SimRig(params, init=init)
    rig.connect()
    ends = [*log.t[1:], log.t[-1] + params.control_period]
    acting, xs, ths = 0.0, [], []
    for t, end, u in zip(log.t, ends, log.u):
        x, _, theta, _ = rig.state()
        xs.append(x / params.x_resolution)
        ths.append((theta - encoder.HANGING) / params.theta_resolution)
        rig.set_volts(acting)
        rig.step_to(t + params.latency)
        acting = float(u)
        rig.set_volts(acting)
        rig.step_to(end)
    return np.array(xs), np.array(ths)


def test_a_batch_of_replays_gives_the_bits_of_each_replay_on_its_own_simrig():
    """simulate_many's one rollout for many (log, parameters, start) is the twin's SimRig fed
    the same volts on the log's time base, bit for bit: irregular periods, a latency, a dead
    band, a start offset, and models with the native friction law (Stribeck, a map along the
    rail) and a reverse gain beside models without, in one call."""
    from twin.fitting.identify import simulate_many

    p = Params().replace(latency=0.004, drive_deadband=0.3)
    free = p.replace(drive_deadband=0.0)
    _, log = run_scenario("chirp", p, 1, duration=3.0)
    g = RigLog.from_arrays("chirp1", log.arrays())
    jittered = RigLog(
        g.name, g.x_counts, g.theta_counts, g.t + np.sin(np.arange(len(g.t))) * 2e-3, g.u
    )
    jobs = [
        (g, p, (0.3, -0.2)),
        (jittered, p.replace(motor_gain=0.5), (0.0, 0.4)),
        (g, free.replace(stribeck_friction=0.3, stribeck_velocity=0.02), (0.0, 0.0)),
        (g, free.replace(rack_friction_map=(0.3, -0.4, 0.2), reverse_gain_ratio=0.8), (0.1, 0.0)),
    ]
    for (glog, q, offset), (xs, ths) in zip(jobs, simulate_many(jobs)):
        q = q.replace(x_noise=0.0, theta_noise=0.0)
        x0, th0 = encoder.to_si(glog.x_counts[0] + offset[0], glog.theta_counts[0] + offset[1], q)
        ref_x, ref_th = _replay_on_simrig(glog, q, (x0, 0.0, th0 + 2 * math.pi * (th0 < 0), 0.0))
        assert np.array_equal(xs, ref_x) and np.array_equal(ths, ref_th)
        assert np.ptp(xs) > 10  # the cart travelled (counts): the laws acted


def test_a_first_reading_that_noise_moved_by_two_counts_does_not_bias_the_fit():
    """Sensor noise of half a count moves a log's first reading by up to 2 counts now and
    then (the fit starts each replay from it, within twin.fitting.identify.START_OFFSET). With the
    start held to 1 count, such a log settled 2 ms off in latency with C1 3 % off."""
    truth = Params().replace(**HIDDEN)
    logs = []
    for seed in (0, 1, 2):
        _, log = run_scenario("chirp", truth, seed, duration=6.0)
        g = RigLog.from_arrays(f"chirp{seed}", log.arrays())
        if seed == 0:  # cart and rod: the first reading only
            g.x_counts[0] -= 1.7
            g.theta_counts[0] += 1.6
        logs.append(g)
    train, validation = split(logs)
    result = fit(train, validation, Params(), "coulomb")
    assert result.values["latency"] == HIDDEN["latency"]
    for name in ("motor_gain", "motor_damping", "cart_friction"):
        assert result.values[name] == pytest.approx(HIDDEN[name], rel=0.01), name


def test_identify_warns_of_a_log_that_hardly_moved_the_cart(tmp_path):
    """One of three chirps was recorded at 0.8 V, which never breaks the rack's friction (the
    cart moves no count): the fit rests on the other two, and identify.py says which log told
    it nothing and how to record one that does; the two moving logs are not named."""
    paths = []
    for seed, volts in ((0, 3.0), (1, 0.8), (2, 3.0)):
        path = tmp_path / f"chirp{seed}.csv"
        log = RunLog(path)
        run_scenario("chirp", Params().replace(excitation_voltage=volts), seed, 3.0, log=log)
        log.close()
        paths.append(str(path))
    out = tmp_path / "fit.toml"
    args = ("--structures", "coulomb", "--no-plots", "--out", str(out))
    r = run_script("scripts/identify.py", *paths, *args, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    warned = [line for line in r.stdout.splitlines() if "hardly excites" in line]
    assert len(warned) == 1 and "in chirp1.csv" in warned[0], r.stdout
    assert warned[0].startswith("WARNING: the cart moved only 0.0 mm")
    assert "--set chirp_amplitude=" in warned[0]
