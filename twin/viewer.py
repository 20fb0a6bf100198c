"""meshcat view of the rig as built, at true scale: the 0.972 m rail and rack with their end
stops, the cart with its pinion turning with x, the rod, the active mode (the lamp on the cart
and the cart's colour) and the applied voltage (an arrow on the cart, 1 cm per volt).

The same scene serves a live twin run, a live hardware run (optionally with a translucent
"shadow" twin), a replay of any log, and a self-contained HTML export.
"""

from __future__ import annotations

import contextlib
import io
import math
import multiprocessing
from pathlib import Path

import meshcat
import meshcat.geometry as g
import meshcat.transformations as tf
import numpy as np

from controller.modes import BRAKE, CHIRP, CODE, LQR, MODES, OFF, SWINGUP
from controller.params import Params
from controller.runlog import Row
from twin.meshcat_server import RecordingWindow, start_server

RAIL_Z = 0.10            # height of the guide shaft, m (models/cartpole_rig.xml)
HINGE_Y = -0.05          # the rod hangs in front of the cart
PINION = (0.0, 0.035, -0.015)
ARROW_M_PER_V = 0.01
MODE_COLOURS = {LQR: 0x2ca02c, SWINGUP: 0x1f77b4, BRAKE: 0xd62728, OFF: 0x7f7f7f,
                CHIRP: 0x9467bd}
LAMP_ON = (0.0, 0.0, 0.045)         # on top of the cart
LAMP_OFF = (0.0, 0.0, -0.02)        # inside the cart body, out of sight


def _material(colour: int, opacity: float = 1.0) -> g.MeshLambertMaterial:
    return g.MeshLambertMaterial(color=colour, opacity=opacity, transparent=opacity < 1.0)


def _along_x() -> np.ndarray:
    """meshcat cylinders run along y; this turns one to run along x."""
    return tf.rotation_matrix(math.pi / 2, [0, 0, 1])


class RigScene:
    """Builds the rig in a meshcat Visualizer and poses it from (x, theta, u, mode)."""

    def __init__(self, vis: meshcat.Visualizer, params: Params, shadow: bool = False,
                 build: bool = True) -> None:
        self.vis, self.params = vis, params
        self.shadow = shadow
        if build:            # False: the objects are already on the server, only pose them
            self._build()

    def _build(self) -> None:
        p, v = self.params, self.vis["rig"]
        v.delete()
        v["rail"].set_object(g.Cylinder(p.rail_length + 0.15, 0.006), _material(0xb4b8bf))
        v["rail"].set_transform(tf.translation_matrix([0, 0, RAIL_Z]) @ _along_x())
        v["rack"].set_object(g.Box([p.rail_length, 0.012, 0.01]), _material(0x404048))
        v["rack"].set_transform(tf.translation_matrix([0, 0.035, RAIL_Z - 0.03]))
        for side, s in (("left", -1), ("right", 1)):
            v[f"stop_{side}"].set_object(g.Box([0.01, 0.04, 0.05]), _material(0xcc2619))
            v[f"stop_{side}"].set_transform(tf.translation_matrix(
                [s * (p.rail_length / 2 + 0.005), 0.02, RAIL_Z - 0.01]))
        for name, opacity in (("cart", 1.0), ("shadow", 0.35)) if self.shadow else \
                (("cart", 1.0),):
            self._build_cart(v[name], opacity)
        for mode, colour in MODE_COLOURS.items():
            v["cart"]["lamp"][mode].set_object(g.Sphere(0.018), _material(colour))

    def _build_cart(self, c, opacity: float) -> None:
        p = self.params
        c["body"].set_object(g.Box([0.12, 0.08, 0.05]), _material(0x2659bf, opacity))
        c["motor"].set_object(g.Cylinder(0.06, 0.018), _material(0xb4b8bf, opacity))
        c["motor"].set_transform(tf.translation_matrix([0, 0.07, -0.005]))
        c["pinion"].set_object(g.Cylinder(0.012, p.pinion_radius), _material(0x303036, opacity))
        c["pinion"]["mark"].set_object(g.Box([0.004, 0.014, p.pinion_radius * 1.6]),
                                       _material(0xffcc00, opacity))
        c["rod"]["tube"].set_object(g.Cylinder(p.rod_length, 0.005), _material(0xdadae0, opacity))
        c["rod"]["tube"].set_transform(tf.translation_matrix([0, 0, p.rod_length / 2]) @
                                       tf.rotation_matrix(math.pi / 2, [1, 0, 0]))
        c["arrow"].set_object(g.Box([1.0, 0.012, 0.012]), _material(0xff8c00, opacity))

    # --- posing ---------------------------------------------------------------------------
    def poses(self, x: float, theta: float, u: float, mode: str
              ) -> dict[str, tuple[np.ndarray, list[float] | None]]:
        """(rigid transform, scale or None) of every moving part for the state (m, rad),
        the applied volts and the mode. Scale is separate because meshcat animations carry
        position and rotation tracks only."""
        p = self.params
        spin = -x / p.pinion_radius
        length = max(abs(u) * ARROW_M_PER_V, 1e-4)
        out = {
            "cart": (tf.translation_matrix([x, 0, RAIL_Z]), None),
            "cart/pinion": (tf.translation_matrix(PINION) @ tf.rotation_matrix(spin, [0, 1, 0]),
                            None),
            "cart/rod": (tf.translation_matrix([0, HINGE_Y, 0]) @
                         tf.rotation_matrix(theta, [0, 1, 0]), None),
            "cart/arrow": (tf.translation_matrix([math.copysign(length / 2 + 0.06, u), 0, 0.04]),
                           [length, 1.0, 1.0]),
        }
        for name in MODE_COLOURS:
            out[f"cart/lamp/{name}"] = (tf.translation_matrix(LAMP_ON if name == mode
                                                              else LAMP_OFF), None)
        return out

    def draw(self, x: float, theta: float, u: float, mode: str,
             shadow: tuple[float, float] | None = None, target=None) -> None:
        """Pose the scene now, or in ``target``, an animation frame."""
        root = (target if target is not None else self.vis)["rig"]
        for path, (matrix, scale) in self.poses(x, theta, u, mode).items():
            if scale is None:
                root[path].set_transform(matrix)
            elif target is None:
                root[path].set_transform(matrix @ np.diag([*scale, 1.0]))
            else:
                root[path].set_transform(matrix)
                root[path].set_property("scale", "vector3", scale)
        if shadow is not None and self.shadow:
            sx, stheta = shadow
            root["shadow"].set_transform(tf.translation_matrix([sx, 0, RAIL_Z]))
            root["shadow/rod"].set_transform(tf.translation_matrix([0, HINGE_Y, 0]) @
                                             tf.rotation_matrix(stheta, [0, 1, 0]))


def open_visualizer(zmq_url: str | None = None) -> meshcat.Visualizer:
    """Start a meshcat server that listens on 127.0.0.1 only (or connect to the one at
    ``zmq_url``). meshcat's own print of the URL is silenced: the scripts print it once."""
    if zmq_url is None:
        _, zmq_url, _ = start_server()
    with contextlib.redirect_stdout(io.StringIO()):
        vis = meshcat.Visualizer(zmq_url=zmq_url)
    return _styled(vis)


def recording_visualizer() -> meshcat.Visualizer:
    """A visualizer that records the scene in this process, for HTML export (no server)."""
    return _styled(meshcat.Visualizer(window=RecordingWindow()))


def _styled(vis: meshcat.Visualizer) -> meshcat.Visualizer:
    vis["/Background"].set_property("top_color", [0.93, 0.95, 0.98])
    vis["/Background"].set_property("bottom_color", [0.80, 0.84, 0.90])
    vis["/Axes"].set_property("visible", False)
    vis["/Cameras/default"].set_transform(tf.translation_matrix([0, 0, 0.35]))
    vis["/Cameras/default/rotated/<object>"].set_property("position", [0.0, 0.25, 1.35])
    return vis


def log_states(log: dict[str, np.ndarray]):
    """(t, x, theta, u, mode) rows of a log, with the measured state (what every rig logs).
    Rows without a finite time and state (nothing to draw) are left out."""
    x, theta = log["x_meas"], log["theta_meas"]
    u = np.nan_to_num(log["u"])
    keep = np.isfinite(log["t"]) & np.isfinite(x) & np.isfinite(theta)
    return zip(log["t"][keep], x[keep], theta[keep], u[keep], log["mode"][keep])


def export_html(log: dict[str, np.ndarray], params: Params, path: str | Path,
                vis: meshcat.Visualizer | None = None, fps: int = 50) -> Path:
    """Write a self-contained HTML animation of the run (opens offline in any browser)."""
    import meshcat.animation as ma

    vis = vis or recording_visualizer()
    scene = RigScene(vis, params)
    anim = ma.Animation(default_framerate=fps)
    t0 = float(log["t"][0]) if len(log["t"]) else 0.0
    for t, x, theta, u, mode in log_states(log):
        with anim.at_frame(vis, round((t - t0) * fps)) as frame:
            scene.draw(x, theta, u, str(mode), target=frame)
    vis.set_animation(anim, play=True, repetitions=1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(vis.static_html())
    return path


class ViewerProcess:
    """Draws the run from a separate process, so viewing costs the control loop only a few
    stores into shared memory (no meshcat I/O, no GIL contention on the 50 Hz path).

    The loop's observer writes the latest (x, theta, u, mode[, shadow]) into a shared array;
    the child process, connected to the meshcat server at ``zmq_url``, draws it at ``rate`` Hz.
    """

    def __init__(self, params: Params, zmq_url: str, rate: float = 30.0,
                 shadow_rig=None) -> None:
        ctx = multiprocessing.get_context("spawn")     # a fresh zmq context in the child
        self.shadow_rig = shadow_rig
        self._shared = ctx.Array("d", 7, lock=False)   # seq, x, theta, u, mode, sx, stheta
        self._stop = ctx.Event()
        self._proc = ctx.Process(target=_draw_loop, daemon=True,
                                 args=(params, zmq_url, rate, shadow_rig is not None,
                                       self._shared, self._stop))

    def start(self) -> ViewerProcess:
        self._proc.start()
        return self

    def stop(self) -> None:
        """Stop drawing (the server and the browser page stay as they are)."""
        self._stop.set()
        self._proc.join(timeout=5)
        if self._proc.is_alive():
            self._proc.terminate()

    def __call__(self, row: Row, log) -> None:
        """The loop's observer: store the row's measured state (what every rig has)."""
        shared = self._shared
        shared[1], shared[2] = row.x_meas, row.theta_meas
        shared[3] = 0.0 if math.isnan(row.u) else row.u
        shared[4] = CODE.get(row.mode, CODE[OFF])
        if self.shadow_rig is not None:
            sx, _, stheta, _ = self.shadow_rig.state()
            shared[5], shared[6] = sx, stheta
        shared[0] += 1.0                                # written last: a new frame is ready


def _draw_loop(params: Params, zmq_url: str, rate: float, shadow: bool, shared, stop) -> None:
    """The child process: draw the latest shared state until told to stop."""
    with contextlib.redirect_stdout(io.StringIO()):    # meshcat prints its URL again
        vis = meshcat.Visualizer(zmq_url=zmq_url)
    scene = RigScene(vis, params, shadow=shadow, build=False)   # start_viewer built it
    seen = -1.0
    while not stop.wait(1.0 / rate):
        seq = shared[0]
        if seq == seen:
            continue
        seen = seq
        x, theta, u, mode, sx, stheta = shared[1:7]
        try:
            scene.draw(x, theta, u, MODES[int(mode)],
                       shadow=(sx, stheta) if shadow else None)
        except Exception:            # noqa: BLE001 - a viewer hiccup must not stop anything
            pass


def start_viewer(params: Params, zmq_url: str | None = None, shadow_rig=None
                 ) -> tuple[str, ViewerProcess]:
    """Start (or connect to) a meshcat server, show the rig, and start the drawing process.
    Returns the browser URL and the observer to give the control loop."""
    vis = open_visualizer(zmq_url)
    RigScene(vis, params, shadow=shadow_rig is not None)
    return vis.url(), ViewerProcess(params, vis.window.zmq_url, shadow_rig=shadow_rig).start()
