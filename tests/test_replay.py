"""One replay, one control period: a twin run on SimRig, the same run in a SimBatch, and the
replay of the run's own log (twin.replay, the replay identification and comparison use) give
the same true states, bit for bit (``==``)."""

import numpy as np
import pytest

from controller.runlog import RunLog
from twin.studies import tuning
from twin.studies.batch import Case, run_batch
from twin.replay import Replay, replay_many, sample_times
from twin.scenarios import Disturbances, get_scenario, initial_state, run_scenario
from twin.simrig import hold_steps

TRUTH = ("x", "x_dot", "theta", "theta_dot")


@pytest.mark.parametrize("stribeck", [0.0, 0.5], ids=["one level", "stribeck"])
@pytest.mark.parametrize("scenario", ["hold", "kick", "chirp"])
def test_a_run_its_batch_and_the_replay_of_its_log_are_the_same_bits(scenario, stribeck):
    p = tuning.scoring_params(get_scenario(scenario).base_params())
    p = p.replace(stribeck_friction=stribeck, latency=0.004)
    duration = 6.0  # past the kick at 5 s
    _, own = run_scenario(scenario, p, 0, duration=duration)
    run = own.arrays()
    # the batch: the same case as the only rig of a SimBatch
    batch_log = RunLog()
    run_batch(
        p,
        [p.dither_amplitude],
        [p.dither_width],
        [Case(scenario, p.cart_friction, 0)],
        duration=duration,
        log=batch_log,
    )
    batch = batch_log.arrays()
    # the replay of the run's own log, from its true start, with its disturbances
    n = len(run["t"])
    start = initial_state(get_scenario(scenario), 0)
    kicks = Disturbances.of(scenario, p).kicks(n)
    (states,) = replay_many([Replay(p, sample_times(run), run["u"], start, kicks=kicks)])
    for k, name in enumerate(TRUTH):
        assert batch[name][:, 0].tolist() == run[name].tolist(), name
        assert states[:, k].tolist() == run[name].tolist(), name
    assert np.ptp(run["x"]) > 0.005  # the cart moved: the laws acted
    if scenario == "kick":
        assert kicks == ((250, -2.0),)
        assert abs(run["theta_dot"][251] - run["theta_dot"][250]) > 1.0  # the kick acted


def test_a_replay_without_its_kick_leaves_the_run_at_the_kick():
    """The kick is not hidden in the physics: without it, the replay parts from the run."""
    p = get_scenario("kick").base_params()
    _, own = run_scenario("kick", p, 0, duration=5.5)
    run = own.arrays()
    start = initial_state(get_scenario("kick"), 0)
    (states,) = replay_many([Replay(p, sample_times(run), run["u"], start)])
    assert states[:251, 3].tolist() == run["theta_dot"][:251].tolist()
    assert abs(states[251, 3] - run["theta_dot"][251]) > 1.0


@pytest.mark.parametrize("latency_steps", [0, 3, 20])
def test_the_hold_on_a_regular_period(latency_steps):
    """A period of 20 physics steps with the latency's steps of the command in force first."""
    source, steps, at = hold_steps((0.0, 0.02), latency_steps * 0.001, 0.001)
    expected = [(-1, latency_steps), (0, 20 - latency_steps)]
    assert list(zip(source, steps)) == [e for e in expected if e[1]]
    assert at == [0, 20]


def test_a_long_logs_periods_are_each_a_whole_period():
    """A log's microsecond times from MuJoCo's running clock (a sequential sum of 0.625 ms
    steps, 32 a period) over 400 s: every period of the replay is 32 steps, the latency's 4
    first. Counted on the running clock, one period was a step short from 161.6 s on, and the
    replay of a long run parted from the run."""
    dt, spp, late = 0.000625, 32, 4
    clock = np.cumsum(np.full(640_000, dt))[spp - 1 :: spp]  # after each period
    t_us = np.rint(np.concatenate([[0.0], clock]) * 1e6).astype(np.int64)
    times = sample_times({"mcu_time_us": t_us})
    source, steps, at = hold_steps(times, late * dt, dt)
    assert at == list(range(0, 20_001 * spp, spp))
    assert steps[0] == late and set(steps[1:-1]) == {spp} and steps[-1] == spp - late
    assert source == list(range(-1, 20_000))


def test_two_kicks_at_one_sample_leave_the_last_ones_rate_as_the_run_does():
    p = get_scenario("kick").base_params()
    _, own = run_scenario("kick", p, 0, duration=1.0)
    run = own.arrays()
    start = initial_state(get_scenario("kick"), 0)
    kicks = ((20, 1.0), (20, -0.5))
    (states,) = replay_many([Replay(p, sample_times(run), run["u"], start, kicks=kicks)])
    (last,) = replay_many([Replay(p, sample_times(run), run["u"], start, kicks=kicks[1:])])
    assert states.tolist() == last.tolist()


def test_a_replay_refuses_volts_that_are_not_numbers():
    p = get_scenario("chirp").base_params()
    u = np.array([0.0, 1.0, float("nan"), 1.0])
    with pytest.raises(ValueError, match="finite"):
        replay_many([Replay(p, np.arange(4) * 0.02, u, (0.0, 0.0, np.pi, 0.0))])


def test_a_batch_runs_every_open_loop_programme_as_its_own_run():
    """chirp, pulses and ramp over arrays: a batch of one seed gives each run's bits; a batch
    of an open-loop programme's several seeds is refused (it would run one seed's)."""
    for scenario in ("chirp", "pulses", "ramp"):
        p = get_scenario(scenario).base_params()
        _, own = run_scenario(scenario, p, 2, duration=2.0)
        log = RunLog()
        run_batch(p, [0.0], [1.0], [Case(scenario, p.cart_friction, 2)], duration=2.0, log=log)
        assert log.column("u")[:, 0].tolist() == own.column("u").tolist(), scenario
        assert log.column("x")[:, 0].tolist() == own.column("x").tolist(), scenario
        with pytest.raises(ValueError, match="one seed"):
            cases = [Case(scenario, p.cart_friction, s) for s in (0, 1)]
            run_batch(p, [0.0], [1.0], cases, duration=0.1)


def test_the_hold_on_irregular_samples():
    """Command k acts from its sample plus the latency to the next command's: with samples at
    0, 0.0213 and 0.0398 s and a 4 ms latency, on 1 ms steps."""
    source, steps, at = hold_steps((0.0, 0.0213, 0.0398), 0.004, 0.001)
    # steps 0-3: before; 4-24 (to 25.3 ms): command 0; then command 1 to 39.8 ms
    assert list(zip(source, steps)) == [(-1, 4), (0, 21), (1, 14)]
    assert at == [0, 21, 39]
    # an interval shorter than the latency: sample 1 is read before command 0 acts
    source, steps, at = hold_steps((0.0, 0.01, 0.03), 0.015, 0.001)
    assert list(zip(source, steps)) == [(-1, 15), (0, 10), (1, 5)]
    assert at == [0, 10, 30]


def test_a_sticking_cart_does_not_part_the_batch_from_the_run():
    """While the rack's friction holds the cart, MuJoCo's solver iterates, and its warm start
    is state that a rollout's start (SimBatch, each period) does not carry: with it on, the
    kick's batch parted from its run in x_dot's last bit at sample 194. The model turns it
    off (models/cartpole_rig.xml)."""
    p = get_scenario("kick").base_params()
    _, own = run_scenario("kick", p, 0, duration=6.0)
    log = RunLog()
    run_batch(
        p,
        [p.dither_amplitude],
        [p.dither_width],
        [Case("kick", p.cart_friction, 0)],
        duration=6.0,
        log=log,
    )
    for name in TRUTH:
        assert log.column(name)[:, 0].tolist() == own.column(name).tolist(), name
