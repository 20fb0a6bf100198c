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
import mujoco
import meshcat.transformations as tf
import numpy as np

from controller.modes import BRAKE, CHIRP, CODE, LQR, MODES, OFF, POLICY, PULSES, RAMP, SWINGUP
from controller.params import Params
from controller.runlog import Row
from twin.viewing.scope import stop_process
from twin.viewing.meshcat_server import RecordingWindow, start_server
from twin.model import build_model

ARROW_M_PER_V = 0.01
MODE_COLOURS = {
    LQR: 0x2CA02C,
    SWINGUP: 0x1F77B4,
    BRAKE: 0xD62728,
    OFF: 0x7F7F7F,
    CHIRP: 0x9467BD,
    RAMP: 0x8C564B,
    POLICY: 0x17BECF,
    PULSES: 0xBCBD22,
}
LAMP_ON = (0.0, 0.0, 0.045)  # on top of the cart
LAMP_OFF = (0.0, 0.0, -0.02)  # inside the cart body, out of sight
#: The geoms that turn with the pinion (about its own axis, by -x / pinion_radius).
PINION_GEOMS = ("pinion", "pinion_mark")


def _material(colour: int, opacity: float = 1.0) -> g.MeshLambertMaterial:
    return g.MeshLambertMaterial(color=colour, opacity=opacity, transparent=opacity < 1.0)


def _colour(rgba: np.ndarray) -> int:
    r, gr, b = (int(round(255 * float(c))) for c in rgba[:3])
    return (r << 16) | (gr << 8) | b


#: meshcat's cylinders run along their y axis, MuJoCo's along z.
_Z_FROM_Y = tf.rotation_matrix(math.pi / 2, [1, 0, 0])


def _geometry(kind: int, size: np.ndarray) -> list[tuple[g.Geometry, np.ndarray]]:
    """meshcat geometry for a MuJoCo geom of ``kind`` and ``size``, each with its transform in
    the geom's frame (a capsule is a cylinder and two spheres)."""
    t = mujoco.mjtGeom
    if kind == t.mjGEOM_BOX:
        return [(g.Box(list(2 * size)), np.eye(4))]
    if kind == t.mjGEOM_SPHERE:
        return [(g.Sphere(float(size[0])), np.eye(4))]
    if kind == t.mjGEOM_CYLINDER:
        return [(g.Cylinder(2 * float(size[1]), float(size[0])), _Z_FROM_Y)]
    if kind == t.mjGEOM_CAPSULE:
        r, h = float(size[0]), float(size[1])
        return [
            (g.Cylinder(2 * h, r), _Z_FROM_Y),
            (g.Sphere(r), tf.translation_matrix([0, 0, h])),
            (g.Sphere(r), tf.translation_matrix([0, 0, -h])),
        ]
    raise ValueError(f"the viewer cannot draw MuJoCo geom type {kind}")


class RigScene:
    """Draws the compiled model's geoms (twin.model.build_model(params, visual=True)) in a
    meshcat Visualizer, so the scene is the model, and poses it from (x, theta, u, mode)."""

    def __init__(
        self, vis: meshcat.Visualizer, params: Params, shadow: bool = False, build: bool = True
    ) -> None:
        self.vis, self.params = vis, params
        self.shadow = shadow
        self.model = build_model(params, visual=True)
        m = self.model
        self._cart_origin = m.body("rail").pos + m.body("cart").pos
        self._rod_origin = m.body("rod").pos.copy()
        self._pinion_origin = m.geom("pinion").pos.copy()
        if build:  # False: the objects are already on the server, only pose them
            self._build()

    def parts(self) -> dict[str, tuple[g.Geometry, int, np.ndarray]]:
        """Every drawn piece of the model: path -> (geometry, colour, transform in its moving
        part's frame). Paths start ``rail/`` (fixed), ``cart/``, ``cart/pinion/`` or
        ``cart/rod/``."""
        m, out = self.model, {}
        rail_pos = m.body("rail").pos
        for i in range(m.ngeom):
            geom = m.geom(i)
            body = m.body(int(m.geom_bodyid[i])).name
            local = tf.translation_matrix(geom.pos) @ tf.quaternion_matrix(geom.quat)
            if body == "rail":
                where = f"rail/{geom.name}"
                local = tf.translation_matrix(rail_pos) @ local
            elif geom.name in PINION_GEOMS:
                where = f"cart/pinion/{geom.name}"
                local = tf.translation_matrix(
                    geom.pos - self._pinion_origin
                ) @ tf.quaternion_matrix(geom.quat)
            else:
                where = f"{body}/{geom.name}" if body == "cart" else f"cart/{body}/{geom.name}"
            rgba = m.mat_rgba[geom.matid[0]] if geom.matid[0] >= 0 else geom.rgba
            for k, (shape, inner) in enumerate(_geometry(int(geom.type[0]), geom.size)):
                out[f"{where}/{k}"] = (shape, _colour(rgba), local @ inner)
        return out

    def _build(self) -> None:
        v = self.vis["rig"]
        v.delete()
        for path, (shape, colour, matrix) in self.parts().items():
            if path.startswith("rail/"):
                v[path].set_object(shape, _material(colour))
                v[path].set_transform(matrix)
        for name, opacity in (("cart", 1.0), ("shadow", 0.35)) if self.shadow else (("cart", 1.0),):
            self._build_cart(v[name], opacity)
        for mode, colour in MODE_COLOURS.items():
            v["cart"]["lamp"][mode].set_object(g.Sphere(0.018), _material(colour))

    def _build_cart(self, c, opacity: float) -> None:
        for path, (shape, colour, matrix) in self.parts().items():
            if path.startswith("cart/"):
                node = c[path.removeprefix("cart/")]
                node.set_object(shape, _material(colour, opacity))
                node.set_transform(matrix)
        c["arrow"].set_object(g.Box([1.0, 0.012, 0.012]), _material(0xFF8C00, opacity))

    # --- posing ---------------------------------------------------------------------------
    def poses(
        self, x: float, theta: float, u: float, mode: str
    ) -> dict[str, tuple[np.ndarray, list[float] | None]]:
        """(rigid transform, scale or None) of every moving part for the state (m, rad),
        the applied volts and the mode. Scale is separate because meshcat animations carry
        position and rotation tracks only."""
        p = self.params
        spin = -x / p.pinion_radius
        length = max(abs(u) * ARROW_M_PER_V, 1e-4)
        out = {
            "cart": (tf.translation_matrix(self._cart_origin + [x, 0, 0]), None),
            "cart/pinion": (
                tf.translation_matrix(self._pinion_origin) @ tf.rotation_matrix(spin, [0, 1, 0]),
                None,
            ),
            "cart/rod": (
                tf.translation_matrix(self._rod_origin) @ tf.rotation_matrix(theta, [0, 1, 0]),
                None,
            ),
            "cart/arrow": (
                tf.translation_matrix([math.copysign(length / 2 + 0.06, u), 0, 0.04]),
                [length, 1.0, 1.0],
            ),
        }
        for name in MODE_COLOURS:
            out[f"cart/lamp/{name}"] = (
                tf.translation_matrix(LAMP_ON if name == mode else LAMP_OFF),
                None,
            )
        return out

    def draw(
        self,
        x: float,
        theta: float,
        u: float,
        mode: str,
        shadow: tuple[float, float] | None = None,
        target=None,
    ) -> None:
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
            root["shadow"].set_transform(tf.translation_matrix(self._cart_origin + [sx, 0, 0]))
            root["shadow/rod"].set_transform(
                tf.translation_matrix(self._rod_origin) @ tf.rotation_matrix(stheta, [0, 1, 0])
            )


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
    # the 0.97 m rail fills about three quarters of the frame (at 1.35 m it was half)
    vis["/Cameras/default/rotated/<object>"].set_property("position", [0.0, 0.2, 1.05])
    return vis


def log_states(log: dict[str, np.ndarray]):
    """(t, x, theta, u, mode) rows of a log, with the measured state (what every rig logs).
    Rows without a finite time and state (nothing to draw) are left out."""
    x, theta = log["x_meas"], log["theta_meas"]
    u = np.nan_to_num(log["u"])
    keep = np.isfinite(log["t"]) & np.isfinite(x) & np.isfinite(theta)
    return zip(log["t"][keep], x[keep], theta[keep], u[keep], log["mode"][keep])


def play(scene: RigScene, log: dict[str, np.ndarray], speed: float = 1.0) -> None:
    """Draw the log's rows (:func:`log_states`) in ``scene`` at ``speed`` times the log's own
    pace: the row at log time t (s) is drawn (t - t0) / speed s of wall time after the start.
    A Ctrl-C (KeyboardInterrupt) passes through."""
    import time

    t_wall0 = time.perf_counter()
    t_log0 = float(log["t"][0])
    for t, x, theta, u, mode in log_states(log):
        delay = t_wall0 + (t - t_log0) / speed - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        scene.draw(x, theta, u, str(mode))


def export_html(
    log: dict[str, np.ndarray],
    params: Params,
    path: str | Path,
    vis: meshcat.Visualizer | None = None,
    fps: int = 50,
) -> Path:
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

    def __init__(self, params: Params, zmq_url: str, rate: float = 30.0, shadow_rig=None) -> None:
        ctx = multiprocessing.get_context("spawn")  # a fresh zmq context in the child
        self.shadow_rig = shadow_rig
        self._shared = ctx.Array("d", 7, lock=False)  # seq, x, theta, u, mode, sx, stheta
        self._stop = ctx.Event()
        self._proc = ctx.Process(
            target=_draw_loop,
            daemon=True,
            args=(params, zmq_url, rate, shadow_rig is not None, self._shared, self._stop),
        )

    def start(self) -> ViewerProcess:
        self._proc.start()
        return self

    def stop(self) -> None:
        """Stop drawing (the server and the browser page stay as they are)."""
        stop_process(self._proc, self._stop)

    def __call__(self, row: Row, log) -> None:
        """The loop's observer: store the row's measured state (what every rig has)."""
        shared = self._shared
        shared[1], shared[2] = row.x_meas, row.theta_meas
        shared[3] = 0.0 if math.isnan(row.u) else row.u
        shared[4] = CODE.get(row.mode, CODE[OFF])
        if self.shadow_rig is not None:
            sx, _, stheta, _ = self.shadow_rig.state()
            shared[5], shared[6] = sx, stheta
        shared[0] += 1.0  # written last: a new frame is ready


def _draw_loop(params: Params, zmq_url: str, rate: float, shadow: bool, shared, stop) -> None:
    """The child process: draw the latest shared state until told to stop."""
    with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its URL again
        vis = meshcat.Visualizer(zmq_url=zmq_url)
    scene = RigScene(vis, params, shadow=shadow, build=False)  # start_viewer built it
    seen = -1.0
    while not stop.wait(1.0 / rate):
        seq = shared[0]
        if seq == seen:
            continue
        seen = seq
        x, theta, u, mode, sx, stheta = shared[1:7]
        try:
            scene.draw(x, theta, u, MODES[int(mode)], shadow=(sx, stheta) if shadow else None)
        except Exception:  # noqa: BLE001 - a viewer hiccup must not stop anything
            pass


def start_viewer(
    params: Params, zmq_url: str | None = None, shadow_rig=None
) -> tuple[str, ViewerProcess]:
    """Start (or connect to) a meshcat server, show the rig, and start the drawing process.
    Returns the browser URL and the observer to give the control loop."""
    vis = open_visualizer(zmq_url)
    RigScene(vis, params, shadow=shadow_rig is not None)
    viewer = ViewerProcess(params, vis.window.zmq_url, shadow_rig=shadow_rig).start()
    viewer.url = vis.url()
    return viewer.url, viewer
