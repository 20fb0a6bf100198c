"""Figures of a run in the style of the paper's Figs 6-9: x, theta, u and mode against t."""

from __future__ import annotations

import textwrap

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controller.encoder import theta_radians, x_metres  # noqa: E402
from controller.estimator import wrap_angles  # noqa: E402
from controller.metrics import SETTLE_BAND, caught_at, holding, settle_time  # noqa: E402
from controller.modes import BRAKE, CHIRP, LQR, OFF, POLICY, PULSES, RAMP, SWINGUP  # noqa: E402
from controller.params import Params  # noqa: E402

#: A row of the mode panel for every mode (controller.modes.MODES), the open-loop ones first.
MODE_LEVELS = (OFF, CHIRP, RAMP, PULSES, POLICY, SWINGUP, BRAKE, LQR)


def display_angle(theta: np.ndarray, balanced: np.ndarray | None = None) -> np.ndarray:
    """theta (rad, any turn) as the run plot draws it: wrapped into (-pi, pi] wherever the rod
    is ``balanced`` (a mask, e.g. controller.metrics.holding), so that balancing reads about 0
    before and after a full turn; elsewhere it goes on continuously from the last balanced
    sample (from the first sample, wrapped, before any), so a rod that swings about hanging
    reads as a swing about pi, not as a square wave between -pi and pi. Where the rod is
    caught in another turn the line is broken (NaN), not joined across 2 pi."""
    wrapped = wrap_angles(np.asarray(theta, float))
    smooth = np.unwrap(wrapped)
    turns = np.round((smooth - wrapped) / (2.0 * np.pi))
    balanced = np.zeros(len(smooth), bool) if balanced is None else np.asarray(balanced, bool)
    out = np.empty(len(smooth))
    k = turns[0] if len(turns) else 0.0
    for i, (value, turn, held) in enumerate(zip(smooth, turns, balanced)):
        if held:
            k = turn
        out[i] = value - 2.0 * np.pi * k
    jumps = np.flatnonzero(np.abs(np.diff(out)) > np.pi)
    return np.insert(out, jumps + 1, np.nan) if len(jumps) else out


def _broken(t: np.ndarray, theta: np.ndarray, balanced) -> tuple[np.ndarray, np.ndarray]:
    """(t, display_angle(theta, balanced)) with a t for every NaN break the angle has."""
    shown = display_angle(theta, balanced)
    if len(shown) == len(t):
        return t, shown
    times = list(t)
    for i in np.flatnonzero(np.isnan(shown)):
        times.insert(int(i), times[int(i)])  # the break's t is the next sample's
    return np.asarray(times), shown


def plot_run(log: dict[str, np.ndarray], params: Params, path: str | Path, title: str) -> Path:
    """Write a PNG of the run (x m, theta rad, u V, mode) against t (s); return its path.

    The measured state is drawn, as every rig logs it; a twin's log also has the true state,
    drawn under it (a real rig's log has NaN there, which draws nothing). The rail's ends,
    the brake zone and the switch angle are in the legends; ``caught_at`` and the settle time
    (controller/metrics.py) are marked; once settled, a panel of its own shows the balance
    (theta in mrad), which the full turn's axis squashes."""
    t = log["t"]
    theta = wrap_angles(log["theta_meas"])
    fig, axes = plt.subplots(
        5, 1, figsize=(9, 10.5), sharex=True, gridspec_kw={"height_ratios": [3, 3, 2, 3, 1.3]}
    )
    ax_x, ax_th, ax_b, ax_u, ax_m = axes
    ax_x.plot(t, log["x_meas"], color="tab:blue", lw=1.2, label="x (measured)")
    ax_x.plot(t, log["x"], color="tab:cyan", lw=0.8, ls="--", label="x (true, twin only)")
    for s in (-1, 1):
        ax_x.axhline(
            s * params.x_limit, color="tab:red", lw=1.0, label="rail ends" if s > 0 else None
        )
        ax_x.axhline(
            s * (params.x_limit - params.brake_zone),
            color="tab:red",
            lw=0.6,
            ls=":",
            label="brake zone" if s > 0 else None,
        )
    ax_x.set_ylabel("x [m]")
    ax_x.set_ylim(-1.1 * params.x_limit, 1.1 * params.x_limit)
    ax_x.legend(loc="upper right", fontsize=7, ncol=2)
    held = holding(np.asarray(log["mode"]), theta, params)
    ax_th.plot(*_broken(t, theta, held), color="tab:green", lw=1.2, label="θ (measured)")
    for s in (-1, 1):
        ax_th.axhline(
            s * params.switch_angle,
            color="gray",
            lw=0.6,
            ls=":",
            label=f"switch angle ±{params.switch_angle:g} rad" if s > 0 else None,
        )
    ax_th.set_ylabel("θ [rad] (0 upright)")
    caught = caught_at(t, held, params)
    settled = settle_time(t, theta)
    caught = None if caught is None or caught.ndim or caught.item() is None else caught.item()
    settled = None if settled is None or settled.ndim or settled.item() is None else settled.item()
    marks = []
    if caught is not None:
        marks.append((caught, "tab:purple", f"caught at {caught:.2f} s"))
    if settled is not None and settled > t[0]:
        marks.append((settled, "tab:brown", f"settled (|θ| < {SETTLE_BAND:g} rad) {settled:.2f} s"))
    for at, color, label in marks:
        for ax in axes:
            ax.axvline(at, color=color, lw=0.8, ls="--", label=label if ax is ax_th else None)
    ax_th.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4, fontsize=7, frameon=False)
    after = held & (t >= max(caught if caught is not None else np.inf, settled or 0.0))
    if after.sum() > 1:  # the balance once settled: the hunting, in mrad
        ax_b.plot(t[after], theta[after] * 1e3, color="tab:green", lw=0.8)
    else:
        note = "the rod was not balanced" if caught is None else "caught, never settled"
        ax_b.text(0.5, 0.5, note, transform=ax_b.transAxes, ha="center", va="center")
    ax_b.set_ylabel("balance\nθ [mrad]")
    ax_u.plot(t, log["u"], color="tab:orange", lw=1.0, drawstyle="steps-post", label="u (PC)")
    if "mcu_volts_mean" in log:  # the MCU's own ticks since the row before (LOOP_REPORT)
        lo, hi = log["mcu_volts_min"], log["mcu_volts_max"]
        ax_u.fill_between(
            t, lo, hi, step="pre", color="tab:purple", alpha=0.25, lw=0, label="MCU's ticks: range"
        )
        ax_u.plot(
            t,
            log["mcu_volts_mean"],
            color="tab:purple",
            lw=0.9,
            drawstyle="steps-pre",
            label="MCU's ticks: mean",
        )
        ax_u.legend(loc="upper right", fontsize=8)
    ax_u.set_ylabel("u [V]")
    modes = list(log["mode"])
    levels = [MODE_LEVELS.index(m) if m in MODE_LEVELS else -1 for m in modes]
    ax_m.plot(t, levels, color="black", lw=1.2, drawstyle="steps-post")
    ax_m.set_yticks(range(len(MODE_LEVELS)), MODE_LEVELS, fontsize=8)
    ax_m.set_ylim(-0.5, len(MODE_LEVELS) - 0.5)
    ax_m.set_ylabel("mode")
    ax_m.set_xlabel("t [s]")
    fig.suptitle("\n".join(textwrap.wrap(title, 90)), fontsize=10)  # a long title whole
    return _save(fig, axes, path)


def _save(fig, axes, path: str | Path) -> Path:
    """Grid every panel, lay the figure out and write it as a PNG at ``path``; return it."""
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_fit(
    name: str,
    t: np.ndarray,
    measured: tuple[np.ndarray, np.ndarray],
    fitted: tuple[np.ndarray, np.ndarray],
    u: np.ndarray,
    params: Params,
    path: str | Path,
    title: str,
) -> Path:
    """Write a PNG of one log against the fitted twin's replay of its volts; return its path.

    ``measured`` and ``fitted`` are (cart, rod) in encoder counts at the log's times ``t`` (s);
    ``u`` the applied volts (V). Panels: x (mm) measured and fitted with the volts on a second
    axis; theta (mrad from hanging) measured and fitted; the residual (counts) against t; and
    the cart's residual against x, where friction that varies along the rail shows as a
    pattern in position."""
    x_m, th_m = x_metres(measured[0], params), theta_radians(measured[1], params)
    x_f, th_f = x_metres(fitted[0], params), theta_radians(fitted[1], params)
    res_x, res_th = fitted[0] - measured[0], fitted[1] - measured[1]
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), gridspec_kw={"height_ratios": [3, 3, 2, 2]})
    ax_x, ax_th, ax_r, ax_p = axes
    ax_x.plot(t, x_m * 1e3, color="tab:blue", lw=1.2, label="x measured")
    ax_x.plot(t, x_f * 1e3, color="tab:red", lw=0.9, ls="--", label="x fitted twin")
    ax_x.set_ylabel("x [mm]")
    ax_u = ax_x.twinx()
    ax_u.plot(t, u, color="tab:orange", lw=0.6, alpha=0.6, drawstyle="steps-post", label="u")
    ax_u.set_ylabel("u [V]", color="tab:orange")
    lines = ax_x.get_legend_handles_labels()
    more = ax_u.get_legend_handles_labels()
    ax_x.legend(lines[0] + more[0], lines[1] + more[1], loc="upper right", fontsize=8)
    ax_th.plot(t, th_m * 1e3, color="tab:green", lw=1.2, label="θ measured")
    ax_th.plot(t, th_f * 1e3, color="tab:red", lw=0.9, ls="--", label="θ fitted twin")
    ax_th.set_ylabel("θ from hanging [mrad]")
    ax_th.legend(loc="upper right", fontsize=8)
    ax_r.plot(t, res_x, color="tab:blue", lw=0.8, label="cart")
    ax_r.plot(t, res_th, color="tab:green", lw=0.8, label="rod")
    ax_r.set_ylabel("residual [counts]")
    ax_r.set_xlabel("t [s]")
    ax_r.legend(loc="upper right", fontsize=8)
    ax_p.plot(x_m * 1e3, res_x, ".", color="tab:blue", ms=2)
    ax_p.set_xlabel("x measured [mm]")
    ax_p.set_ylabel("cart residual [counts]")
    for ax in (ax_x, ax_th, ax_r):
        ax.set_xlim(t[0], t[-1])
    fig.suptitle(f"{title}\n{name}", fontsize=10)
    return _save(fig, axes, path)


def timing_path(path: str | Path) -> Path:
    """Where the timing histograms of the run plot ``path`` go: ``run.png`` ->
    ``run-timing.png``."""
    path = Path(path)
    return path.with_name(f"{path.stem}-timing{path.suffix or '.png'}")


def plot_timing(
    log: dict[str, np.ndarray], params: Params, path: str | Path, title: str, timeout_s=None
) -> Path:
    """Write a PNG of a rig run's timing (the serial rig's ``period_ms`` and ``rtt_ms``
    columns): the histogram of each period's error from the control period (ms; the first
    period, which has no period before it, left out) and of the round-trip times (ms), each
    with its median, 99th percentile and largest, and the reply timeout ``timeout_s`` (s)
    where given; return its path."""
    period = np.asarray(log["period_ms"], float)[1:]
    error = period - params.control_period * 1e3
    rtt = np.asarray(log["rtt_ms"], float)
    error, rtt = error[np.isfinite(error)], rtt[np.isfinite(rtt)]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, values, what, color in (
        (axes[0], error, "period error [ms] (period − 1/control_rate)", "tab:blue"),
        (axes[1], rtt, "round trip [ms] (request to reply)", "tab:orange"),
    ):
        if len(values):
            ax.hist(values, bins=60, color=color, alpha=0.8, log=True)
            q50, q99, top = np.percentile(values, 50), np.percentile(values, 99), values.max()
            ax.axvline(q50, color="black", lw=0.8, label=f"median {q50:.3f}")
            ax.axvline(q99, color="gray", lw=0.8, ls="--", label=f"99 % {q99:.3f}")
            ax.axvline(top, color="tab:red", lw=0.8, ls=":", label=f"largest {top:.3f}")
        if timeout_s is not None and ax is axes[1]:
            ax.axvline(
                timeout_s * 1e3, color="tab:red", lw=1.2, label=f"reply timeout {timeout_s * 1e3:g}"
            )
        ax.set_xlabel(what)
        ax.set_ylabel("periods")
        ax.legend(fontsize=8)
    fig.suptitle("\n".join(textwrap.wrap(f"{title}: {len(rtt)} periods", 90)), fontsize=10)
    return _save(fig, axes, path)
