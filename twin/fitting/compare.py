"""The twin against a rig's log: replay its commands, and predict k steps from measured states.

- **Replay.** The twin starts at the log's first measured state and is fed every logged volt,
  open loop; the per-state RMSE says how far the whole run drifts (meaningful for open-loop
  logs; a closed-loop log's replay leaves the rig's path once the two disagree).
- **k-step prediction.** Every k periods the twin is re-anchored to the measured state (the
  counts, and the PC's finite-difference velocities) with the command then in force, and fed
  the next k logged volts; the error at the end is the model's error over that horizon, and
  it is as meaningful on a balancing run as on an excitation.

Only what every rig logs is read: x_meas, theta_meas, x_dot_est, theta_dot_est and u.
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.estimator import wrap_angles
from controller.modes import BRAKE, CHIRP, OFF, PULSES, RAMP
from controller.params import Params
from controller.metrics import travel_warning
from twin.fitting.fit_report import FAIL_FLOORS, QUANTISATION_FLOOR
from twin.replay import Replay, replay_many, sample_times
from twin.simrig import on_rail

#: The modes of an open-loop log (an excitation on the hanging rod, with the shield's braking):
#: its free replay, fed the logged volts, stays near the rig's with a right twin, so it is
#: gated too. A balancing log's free replay diverges within a second whatever the model.
OPEN_LOOP_MODES = frozenset({CHIRP, PULSES, RAMP, BRAKE, OFF})

#: The horizons (s) at which the drift gate reads x's and theta's prediction errors (the shadow
#: twin re-anchors every X_HORIZON, twin/fitting/shadow.py).
X_HORIZON, THETA_HORIZON = 0.5, 0.1
#: The horizons (s) of the k-step prediction errors.
HORIZONS = (THETA_HORIZON, X_HORIZON, 1.0)
#: The drift gate's defaults: the largest RMS error of x predicted X_HORIZON ahead (m), and of
#: theta THETA_HORIZON ahead (rad). compare.py gates a log with them, and the shadow twin warns
#: past the first (twin/fitting/shadow.py).
X_GATE, THETA_GATE = 0.004, 0.02


@dataclass(frozen=True)
class Comparison:
    """RMS errors of a replay and of the k-step predictions (m, rad, m/s, rad/s)."""

    replay_rmse: dict[str, float]
    kstep: dict[float, dict[str, float]]  # horizon s -> {"x": m, "theta": rad}
    t: np.ndarray
    measured: dict[str, np.ndarray]
    replayed: dict[str, np.ndarray]
    open_loop: bool = False  # every mode of the log in OPEN_LOOP_MODES
    x_resolution: float = Params().x_resolution  # m a count, for the free replay's floors

    def free_replay_floors(self) -> float:
        """The free replay's x error in quantisation floors (counts RMS / 1/sqrt(12))."""
        return self.replay_rmse["x"] / self.x_resolution / QUANTISATION_FLOOR


def measured_state(log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The state every rig logs: x_meas, the estimated velocities, theta_meas (continuous)."""
    return {
        "x": log["x_meas"],
        "x_dot": log["x_dot_est"],
        "theta": np.unwrap(wrap_angles(log["theta_meas"])),
        "theta_dot": log["theta_dot_est"],
    }


STATE = ("x", "x_dot", "theta", "theta_dot")


def replay(log: dict[str, np.ndarray], params: Params) -> dict[str, np.ndarray]:
    """The twin from the log's first measured state, fed every logged volt on the log's time
    base (twin.replay): its state (m, m/s, rad, rad/s) at each sample."""
    if not len(log["u"]):
        raise ValueError("the log has no rows: there is nothing to replay")
    m = measured_state(log)
    start = on_rail([m[c][0] for c in STATE], params)
    (states,) = replay_many(
        [Replay(params, sample_times(log), np.nan_to_num(log["u"]), start)], nthread=1
    )
    return dict(zip(STATE, states.T))


def kstep_errors(
    log: dict[str, np.ndarray], params: Params, horizon: float, stride: float | None = None
) -> dict[str, float]:
    """RMS error (m, rad) of the twin's prediction ``horizon`` s ahead of a measured state,
    from a start every ``stride`` s (default: the horizon, so windows that do not overlap).
    With one stride for every horizon, the starts are the same, and a longer horizon's error
    carries on each shorter one's; with each its own, the 1 s error was once under the 0.5 s
    one, from other starts. Each window is a replay (twin.replay) from the measured state
    with the command then in force; all of them are stepped at once."""
    k = max(1, round(horizon * params.control_rate))
    every = k if stride is None else max(1, round(stride * params.control_rate))
    m = measured_state(log)
    u = np.nan_to_num(log["u"])
    times = sample_times(log)
    starts = range(1, len(u) - k, every)
    if not starts:
        raise ValueError(f"the log ({len(u)} periods) is shorter than the {horizon} s horizon")
    windows = [
        Replay(
            params,
            times[start : start + k + 1],
            u[start : start + k + 1],
            on_rail([m[c][start] for c in STATE], params),
            acting=float(u[start - 1]),
        )
        for start in starts
    ]
    ends = np.array([states[-1] for states in replay_many(windows)])
    ends_at = np.array(starts) + k
    ex = ends[:, 0] - m["x"][ends_at]
    eth = ends[:, 2] - m["theta"][ends_at]
    return {
        "x": float(np.sqrt(np.mean(np.square(ex)))),
        "theta": float(np.sqrt(np.mean(np.square(eth)))),
    }


def horizon_note(c: Comparison) -> str | None:
    """Why a longer horizon's cart error can be less than a shorter one's (from the same
    starts), when it is: None when the errors grow with the horizon."""
    hs = sorted(c.kstep)
    for short, long in zip(hs, hs[1:]):
        if c.kstep[long]["x"] < c.kstep[short]["x"]:
            return (
                f"note: x is predicted better {long:g} s ahead than {short:g} s ahead. With dry "
                "friction an error need not grow: the cart stops where the friction holds it, "
                "in the twin and on the rig alike, and a reversal of the drive undoes some of it"
            )
    return None


def compare(log: dict[str, np.ndarray], params: Params) -> Comparison:
    """Replay and k-step errors of ``log`` against the twin of ``params``."""
    m = measured_state(log)
    sim = replay(log, params)
    rmse = {c: float(np.sqrt(np.nanmean((sim[c] - m[c]) ** 2))) for c in m}
    kstep = {h: kstep_errors(log, params, h, stride=max(HORIZONS)) for h in HORIZONS}
    modes = set(np.asarray(log["mode"]).tolist()) if "mode" in log else set()
    open_loop = bool(modes) and modes <= OPEN_LOOP_MODES
    return Comparison(rmse, kstep, log["t"], m, sim, open_loop, params.x_resolution)


def plot(c: Comparison, path: Path, title: str) -> Path:
    """Measured against simulated x and theta over t, in the style of the paper's Fig. 8."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, key, unit in zip(axes, ("x", "theta"), ("m", "rad")):
        ax.plot(c.t, c.measured[key], color="tab:blue", lw=1.2, label="measured (rig log)")
        ax.plot(
            c.t,
            c.replayed[key],
            color="tab:orange",
            lw=1.0,
            ls="--",
            label="twin, fed the logged volts",
        )
        ax.set_ylabel(f"{'θ' if key == 'theta' else key} [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def excitation_warning(c: Comparison) -> str | None:
    """What to say of a log that hardly moved the cart (twin.fitting.fit_report.travel_warning),
    else None: passing the gates on it says little."""
    warning = travel_warning("this log", c.measured["x"])
    return None if warning is None else f"{warning}; passing the gates on it says little"


#: How the replay's RMSE of each state is shown: (unit, factor from SI).
RMSE_UNITS = {
    "x": ("mm", 1e3),
    "x_dot": ("mm/s", 1e3),
    "theta": ("mrad", 1e3),
    "theta_dot": ("mrad/s", 1e3),
}


def rmse_text(c: Comparison) -> list[str]:
    """The replay's RMSE of each state with its unit: ``x 5.50 mm``, ..."""
    out = []
    for k, v in c.replay_rmse.items():
        unit, factor = RMSE_UNITS.get(k, ("", 1.0))
        out.append(f"{k} {v * factor:.2f} {unit}".rstrip())
    return out


def report_html(c: Comparison, params: Params, png: Path, title: str, verdict: str) -> str:
    """A self-contained HTML page: the verdict, the error table, the plot and the parameters."""
    rows = "".join(
        f"<tr><td>replay RMSE {html.escape(k)}</td><td>{html.escape(v)}</td></tr>"
        for k, v in zip(c.replay_rmse, (t.split(" ", 1)[1] for t in rmse_text(c)))
    )
    rows += "".join(
        f"<tr><td>{h:g} s prediction, x [m]</td><td>{e['x']:.4g}</td></tr>"
        f"<tr><td>{h:g} s prediction, θ [rad]</td><td>{e['theta']:.4g}</td></tr>"
        for h, e in c.kstep.items()
    )
    image = base64.b64encode(png.read_bytes()).decode()
    names = (
        "motor_gain",
        "motor_damping",
        "cart_friction",
        "stribeck_friction",
        "stribeck_velocity",
        "rack_friction_map",
        "reverse_gain_ratio",
        "drive_deadband",
        "rod_damping",
        "latency",
        "cart_mass",
        "rod_mass",
        "rod_length",
    )
    table = "".join(f"<tr><td>{n}</td><td>{getattr(params, n)!r}</td></tr>" for n in names)
    return (
        f"<!doctype html><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<h1>{html.escape(title)}</h1><p><b>{html.escape(verdict)}</b></p>"
        f"<table border=1 cellpadding=4>{rows}</table>"
        f"<p><img src='data:image/png;base64,{image}'></p>"
        f"<h2>Parameters</h2><table border=1 cellpadding=4>{table}</table>"
    )


def gate_failures(
    c: Comparison, x_gate: float, theta_gate: float, free_floors: float = FAIL_FLOORS
) -> list[str]:
    """The prediction errors past their gates: x X_HORIZON ahead (m), theta THETA_HORIZON
    ahead (rad), and for an open-loop log the free replay's x past ``free_floors``
    quantisation floors.

    The horizons are chosen so the gates hold on balancing runs too, where an upright rod's
    prediction diverges within a second whatever the model. The k-step gates re-anchor to the
    measured state every window, so a twin that misses the rack's friction along the rail can pass
    them (2.6 mm at 0.5 s against 4 mm) while its free replay is 17 mm off: on an excitation log the
    free replay is gated too, at the floors past which commissioning fails a fit
    (twin.fitting.fit_report.FAIL_FLOORS; a rig's timing jitter alone leaves up to about 30)."""
    failed = []
    if c.open_loop and not c.free_replay_floors() <= free_floors:
        failed.append(
            f"the free replay's x is off by {c.replay_rmse['x'] * 1e3:.2f} mm RMS, "
            f"{c.free_replay_floors():.0f}x the quantisation floor (gate {free_floors:g}x on "
            "an open-loop log): the twin misses the physics, however well it predicts from "
            "each measured state"
        )
    x_err, th_err = c.kstep[X_HORIZON]["x"], c.kstep[THETA_HORIZON]["theta"]
    if not x_err <= x_gate:
        failed.append(
            f"x predicted {X_HORIZON:g} s ahead is off by {x_err * 1e3:.2f} mm RMS "
            f"(gate {x_gate * 1e3:g} mm)"
        )
    if not th_err <= theta_gate:
        failed.append(
            f"theta predicted {THETA_HORIZON:g} s ahead is off by {th_err:.4f} rad RMS "
            f"(gate {theta_gate:g} rad)"
        )
    return failed


__all__ = [
    "HORIZONS",
    "THETA_HORIZON",
    "X_HORIZON",
    "Comparison",
    "compare",
    "gate_failures",
    "horizon_note",
    "kstep_errors",
    "plot",
    "replay",
    "report_html",
]
