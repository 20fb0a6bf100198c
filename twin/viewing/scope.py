"""A live scope of a run in the browser: x, theta, u and the mode (and the shadow twin's
prediction, where it runs) as they happen, with a few seconds of history, beside the meshcat
3D view when one runs.

The plotting and the streaming are Bokeh's (a Bokeh server: its documents stream new rows
to the page over a WebSocket; https://bokeh.org). Bokeh was chosen over Foxglove's SDK
because its page is served by the project itself on loopback and needs nothing installed or
online in the browser; the Foxglove app opens the run's MCAP log (controller/mcaplog.py)
afterwards.

Off the control loop's path: the loop's observer (:class:`ScopeProcess`, called once a
period) only writes the row into a ring of shared memory and counts it, as the 3D viewer's
observer does (twin/viewing/viewer.py). A separate process runs the Bokeh server on 127.0.0.1; each
page's session reads the rows it has not yet sent every ``refresh`` s and streams them.

On the page, the ColumnDataSource named ``scope`` holds the rows shown (columns t s, x m,
theta rad, u V, mode (its index in controller.modes.MODES), shadow_x m, shadow_theta rad,
wall s: the wall time the loop logged the row, period: the loop's period index), and the Div
named ``readout`` the latest t, mode and volts as text.
"""

from __future__ import annotations

import math
import multiprocessing
import socket
import time
from typing import TYPE_CHECKING

import numpy as np

from controller.modes import MODES, OFF
from controller.params import Params
from controller.runlog import Row

if TYPE_CHECKING:
    from twin.fitting.shadow import ShadowTwin

#: The columns of a scope row, in the ring's order.
COLUMNS = ("t", "x", "theta", "u", "mode", "shadow_x", "shadow_theta", "wall", "period")
#: Rows the ring holds: 20 s at 50 Hz, far more than a page's refresh can fall behind.
RING = 1024
CODE = {mode: float(i) for i, mode in enumerate(MODES)}


def stop_process(proc, stop) -> None:
    """Ask a drawing or serving child process to end (its ``stop`` Event), give it 5 s, then
    terminate it: the 3D viewer's (twin/viewing/viewer.py) and the scope's."""
    stop.set()
    proc.join(timeout=5)
    if proc.is_alive():
        proc.terminate()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ScopeProcess:
    """The scope's server process and the loop's observer that feeds it.

    Args:
        params: the run's parameters (the rail, the switch angle, the control rate).
        history: seconds of history each trace shows.
        refresh: s between a page's updates; each streams every row since the last, so
            the page has every 50 Hz period. 10 Hz: in software-rendered headless Chromium
            on 2 cores beside a real-time hardware.py run, a page updated at 20 Hz fell 1-2 s
            behind; at 10 Hz its newest row is about 0.1-0.2 s old.
        shadow_rig: the shadow twin (twin/fitting/shadow.py), whose predicted x and theta are drawn
            too; None for none.
        viewer_url: the meshcat viewer's URL, shown beside the scope; None for none.
        port: the TCP port on 127.0.0.1 (a free one by default).
    """

    def __init__(
        self,
        params: Params,
        history: float = 5.0,
        refresh: float = 0.1,
        shadow_rig: ShadowTwin | None = None,
        viewer_url: str | None = None,
        port: int | None = None,
    ) -> None:
        ctx = multiprocessing.get_context("spawn")  # no state of the loop's process
        self.shadow_rig = shadow_rig
        self.port = port or _free_port()
        self.url = f"http://127.0.0.1:{self.port}/scope"
        self._ring = ctx.Array("d", RING * len(COLUMNS), lock=False)
        self._count = ctx.Value("q", 0, lock=False)  # rows written so far
        self._ready = ctx.Event()
        self._stop = ctx.Event()
        rows = max(2, round(history * params.control_rate))
        self._proc = ctx.Process(
            target=_serve,
            daemon=True,
            args=(
                params,
                self.port,
                rows,
                refresh,
                shadow_rig is not None,
                viewer_url,
                self._ring,
                self._count,
                self._ready,
                self._stop,
            ),
        )

    def start(self, timeout: float = 60.0) -> ScopeProcess:
        """Start the server; return once it listens (RuntimeError if it does not)."""
        self._proc.start()
        if not self._ready.wait(timeout):
            self.stop()
            raise RuntimeError(f"the scope's server did not start on {self.url} in {timeout} s")
        return self

    def stop(self) -> None:
        """Stop the server (an open page keeps what it shows)."""
        stop_process(self._proc, self._stop)

    def __call__(self, row: Row, log) -> None:
        """The loop's observer: the row's measured state into the ring (a few stores)."""
        k = self._count.value
        base = (k % RING) * len(COLUMNS)
        ring = self._ring
        ring[base] = row.t
        ring[base + 1] = row.x_meas
        ring[base + 2] = row.theta_meas
        ring[base + 3] = row.u if not math.isnan(row.u) else 0.0
        ring[base + 4] = CODE.get(row.mode, CODE[OFF])
        if self.shadow_rig is not None:
            sx, _, stheta, _ = self.shadow_rig.state()
            ring[base + 5], ring[base + 6] = sx, stheta
        else:
            ring[base + 5] = ring[base + 6] = math.nan
        ring[base + 7] = time.time()
        ring[base + 8] = row.period
        self._count.value = k + 1  # written last: the row is ready


def _rows_since(ring, count, seen: int) -> tuple[dict[str, list], int]:
    """The ring's rows from ``seen`` on (at most RING of them), as columns; the new count."""
    now = count.value
    first = max(seen, now - RING + 1)
    data = np.frombuffer(ring, dtype=float).reshape(RING, len(COLUMNS))
    picked = data[[k % RING for k in range(first, now)]] if now > first else data[:0]
    return {c: picked[:, i].tolist() for i, c in enumerate(COLUMNS)}, now


#: The scope's panels: (name, title, its lines as (column, colour, legend)).
PANELS = (
    ("x", "x [m]", (("x", "royalblue", "measured"), ("shadow_x", "crimson", "shadow"))),
    (
        "theta",
        "θ [rad] (0 upright)",
        (("theta", "green", "measured"), ("shadow_theta", "crimson", "shadow")),
    ),
    ("u", "u [V]", (("u", "darkorange", "applied"),)),
    ("mode", "mode", (("mode", "black", "mode"),)),
)


def _figures(source, params: Params, shadow: bool) -> list:
    """The four panels of :data:`PANELS` on one time axis, with the rail, the switch angle,
    the voltage limit and the modes as their ranges and marks."""
    from bokeh.models import Range1d, Span
    from bokeh.plotting import figure

    figs = []
    for name, title, lines in PANELS:
        kwargs = {"x_range": figs[0].x_range} if figs else {}
        fig = figure(height=160, width=720, title=title, name=f"scope_{name}", **kwargs)
        for col, colour, legend in lines:
            if shadow or not col.startswith("shadow"):
                fig.line("t", col, source=source, color=colour, legend_label=legend)
        fig.legend.location = "top_left"
        fig.legend.label_text_font_size = "8pt"
        figs.append(fig)
    figs[0].y_range = Range1d(-params.x_limit * 1.05, params.x_limit * 1.05)
    for s in (-1, 1):
        figs[1].add_layout(
            Span(location=s * params.switch_angle, dimension="width", line_dash="dotted")
        )
    figs[2].y_range = Range1d(-params.voltage_limit * 1.05, params.voltage_limit * 1.05)
    figs[3].y_range = Range1d(-0.5, len(MODES) - 0.5)
    figs[3].yaxis.ticker = list(range(len(MODES)))
    figs[3].yaxis.major_label_overrides = {i: m for i, m in enumerate(MODES)}
    figs[-1].xaxis.axis_label = "t [s]"
    return figs


def _readout(new: dict[str, list]) -> str:
    """The readout's text for the newest of ``new``'s rows."""
    mode = MODES[int(new["mode"][-1])]
    return (
        f"t = {new['t'][-1]:.2f} s &nbsp; mode {mode} &nbsp; u = {new['u'][-1]:+.2f} V "
        f"&nbsp; x = {new['x'][-1]:+.3f} m &nbsp; θ = {new['theta'][-1]:+.3f} rad"
    )


def _page(params, rows, refresh, shadow, viewer_url, ring, count):
    """The Bokeh document handler of one page: the readout, the panels, the 3D view beside
    them where one runs, and the periodic update that streams the ring's new rows."""
    from bokeh.layouts import column, row
    from bokeh.models import ColumnDataSource, Div

    def document(doc) -> None:
        source = ColumnDataSource({c: [] for c in COLUMNS}, name="scope")
        readout = Div(text="waiting for the run", name="readout", width=600)
        scope = column(readout, *_figures(source, params, shadow))
        if viewer_url:
            frame = f'<iframe src="{viewer_url}" width="640" height="720" style="border:0">'
            doc.add_root(row(scope, Div(text=frame + "</iframe>", name="viewer")))
        else:
            doc.add_root(scope)
        doc.title = "cartpole-twin scope"
        state = {"seen": max(0, count.value - rows)}

        def update() -> None:
            new, state["seen"] = _rows_since(ring, count, state["seen"])
            if new["t"]:
                source.stream(new, rollover=rows)
                readout.text = _readout(new)

        doc.add_periodic_callback(update, max(1, round(refresh * 1000)))

    return document


def _serve(params, port, rows, refresh, shadow, viewer_url, ring, count, ready, stop) -> None:
    """The child process: the Bokeh server on 127.0.0.1:``port`` until told to stop, at
    normal priority whatever its parent's (a real-time loop's child inherits SCHED_FIFO)."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass
    from bokeh.application import Application
    from bokeh.application.handlers.function import FunctionHandler
    from bokeh.server.server import Server
    from tornado.ioloop import PeriodicCallback

    handler = FunctionHandler(_page(params, rows, refresh, shadow, viewer_url, ring, count))
    server = Server(
        {"/scope": Application(handler)},
        address="127.0.0.1",
        port=port,
        allow_websocket_origin=[f"127.0.0.1:{port}", f"localhost:{port}"],
        num_procs=1,
    )
    server.start()
    PeriodicCallback(lambda: stop.is_set() and server.io_loop.stop(), 100).start()
    ready.set()
    server.io_loop.start()


def start_scope(
    params: Params, shadow_rig: ShadowTwin | None = None, viewer_url: str | None = None
) -> ScopeProcess:
    """Start the scope's server on 127.0.0.1 (a free port); the observer to give the control
    loop, whose ``url`` to open."""
    return ScopeProcess(params, shadow_rig=shadow_rig, viewer_url=viewer_url).start()
