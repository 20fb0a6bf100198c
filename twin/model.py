"""Build the MuJoCo model of the rig from a :class:`~controller.params.Params`.

models/cartpole_rig.xml gives the structure and, as shipped, the default numbers; this module
writes every parameter of the run into the spec before compiling, so the parameters are the one
authority and an override always reaches the compiled model: the physics and the geometry that
follows from it (the rack and its stops from rail_length, the rod from rod_length, the rail's
height so the hanging rod clears the floor). The viewer draws the compiled geoms
(twin/viewing/viewer.py), so it shows what the model is.

A run's physics model (``visual=False``) leaves out the geoms, which have no mass and collide
with nothing, and the sensors, which no run reads: the dynamics are the same bits, faster.
"""

from __future__ import annotations

import fcntl
import math
import subprocess
import sys
import threading
from pathlib import Path

import mujoco
import numpy as np

from controller.params import Params

MODELS = Path(__file__).resolve().parent.parent / "models"
RIG_XML = MODELS / "cartpole_rig.xml"
SCENE_XML = MODELS / "scene.xml"

#: Index of the cart slide and rod hinge in qpos/qvel (checked against the names on build).
CART, ROD = 0, 1
#: The twin's native plugin (twin/native/rack_friction.c): Stribeck friction and the friction
#: map along the rail, on the cart's friction constraint every physics step.
NATIVE_DIR = Path(__file__).resolve().parent / "native"
FRICTION_PLUGIN = "cartpole.rack_friction"
FRICTION_LIBRARY = NATIVE_DIR / "build" / "librack_friction.so"
#: The model's custom numeric the plugin reads: [dof, stribeck_friction, stribeck_velocity,
#: x_lo, x_hi, knot_0, ...] (N, m/s, m, N).
FRICTION_LAW = "rack_friction"
#: A sliding level of 0 makes no friction row for the plugin to set; with a law, the model's
#: level is at least this (N).
MIN_SLIDING = 1e-12
_plugin_lock = threading.Lock()
_plugin_loaded = False
#: The hanging rod's tip clears the scene's floor by this much, m.
FLOOR_CLEARANCE = 0.1
#: How far the guide shaft runs past each end of the rack, m (visual only).
SHAFT_OVERHANG = 0.075


def rod_radius(spec: mujoco.MjSpec) -> float:
    """Radius of the aluminium tube, m: the rod geom's (only its negligible spin inertia
    depends on it)."""
    return float(spec.geom("rod_tube").size[0])


def rod_inertia(params: Params, radius: float) -> np.ndarray:
    """Principal inertia (kg m^2) of the uniform rod about its centre: m l^2 / 12 across it,
    m r^2 / 2 about its own axis (which no joint turns)."""
    m, length = params.rod_mass, params.rod_length
    across = m * length * length / 12.0
    return np.array([across, across, m * radius**2 / 2.0])


def friction_law(params: Params) -> list[float] | None:
    """The plugin's numeric for ``params`` (see FRICTION_LAW), or None where the rack's
    friction is one level (no Stribeck term, no map): then the model has no plugin."""
    if params.stribeck_friction == 0.0 and not params.rack_friction_map:
        return None
    return [
        float(CART),
        params.stribeck_friction,
        params.stribeck_velocity,
        -params.x_limit,
        params.x_limit,
        *params.rack_friction_map,
    ]


def knots_read(params: Params, lo: float, hi: float) -> range:
    """The knots of ``params.rack_friction_map`` whose values the plugin reads for a cart
    anywhere in [``lo``, ``hi``] (m): those of each interval between knots the cart is in (with
    a margin of 1e-6 of one), the end knot beyond an end. Any other knot's value is never
    read, so it cannot change a run that stays there, to the bit."""
    n = len(params.rack_friction_map)
    if n <= 1:
        return range(n)
    scale = (n - 1) / (2.0 * params.x_limit)  # friction_law's x_lo, x_hi: -+x_limit
    first = math.floor((lo + params.x_limit) * scale - 1e-6)
    last = math.floor((hi + params.x_limit) * scale + 1e-6) + 1
    return range(min(max(first, 0), n - 1), min(max(last, 0), n - 1) + 1)


def shifts_alike(params: Params, lo: float, hi: float, shift: float) -> bool:
    """Whether a run of ``params`` whose cart stays in [``lo``, ``hi``] (m) runs the same
    moved ``shift`` m along the rail: nothing in the twin depends on where the cart is but
    the friction map and the stops (the motor's force, the friction level and the rod's
    dynamics do not), so without a map, and with both runs clear of the stops (by a
    micrometre), its cart moves ``shift`` further at every step and its rod the same."""
    clear = params.x_limit - 1e-6
    return not params.rack_friction_map and -clear < lo - abs(shift) and hi + abs(shift) < clear


def load_friction_plugin() -> None:
    """Load the native friction plugin into MuJoCo, once a process (built with ``make -C
    twin/native`` first if it is missing). Raises RuntimeError saying what to install."""
    global _plugin_loaded
    with _plugin_lock:
        if _plugin_loaded:
            return
        NATIVE_DIR.joinpath("build").mkdir(exist_ok=True)
        with open(NATIVE_DIR / "build" / ".lock", "a") as lock:  # one make at a time
            fcntl.flock(lock, fcntl.LOCK_EX)
            r = subprocess.run(
                ["make", "-s", "-C", str(NATIVE_DIR), f"PYTHON={sys.executable}"],
                capture_output=True,
                text=True,
            )
        if r.returncode or not FRICTION_LIBRARY.exists():
            raise RuntimeError(
                f"cannot build the twin's friction plugin (make -C {NATIVE_DIR}): "
                f"{(r.stderr or r.stdout).strip()}; Stribeck friction and a rack friction map "
                "need a C compiler (apt install gcc make)"
            )
        mujoco.mj_loadPluginLibrary(str(FRICTION_LIBRARY))
        _plugin_loaded = True


def build_spec(params: Params, scene: bool = False, visual: bool = True) -> mujoco.MjSpec:
    """The rig's MjSpec with ``params`` applied (``scene`` adds floor, light and camera;
    ``visual=False`` leaves out the geoms and sensors, for a run's physics)."""
    spec = mujoco.MjSpec.from_file(str(SCENE_XML if scene else RIG_XML))
    _physics(spec, params)
    _geometry(spec, params)
    if not visual:
        for element in [*spec.geoms, *spec.sensors, *spec.sites]:
            if element.name != "floor":
                spec.delete(element)
    return spec


def _physics(spec: mujoco.MjSpec, params: Params) -> None:
    opt = spec.option
    opt.timestep = params.physics_timestep
    opt.gravity = [0.0, 0.0, -params.gravity]
    opt.noslip_iterations = params.noslip_iterations
    slide = spec.joint("cart_slide")
    slide.range = [-params.x_limit, params.x_limit]
    slide.frictionloss = params.cart_friction
    law = friction_law(params)
    if law is not None:  # the level set every physics step, natively (twin/native)
        load_friction_plugin()
        slide.frictionloss = max(params.cart_friction, MIN_SLIDING)
        spec.add_numeric(name=FRICTION_LAW, data=law)
        spec.activate_plugin(FRICTION_PLUGIN)
        spec.add_plugin(name="rack", plugin_name=FRICTION_PLUGIN, active=True)
        cart = spec.body("cart")
        cart.plugin.name, cart.plugin.active = "rack", True
    slide.solref_limit = [params.endstop_timeconst, 1.0]
    spec.joint("rod_hinge").damping[0] = params.rod_damping
    spec.body("cart").mass = params.cart_mass
    rod = spec.body("rod")
    rod.mass = params.rod_mass
    rod.ipos = [0.0, 0.0, params.rod_length / 2.0]
    rod.inertia = rod_inertia(params, rod_radius(spec))
    motor = spec.actuator("motor")
    motor.gainprm[0] = params.motor_gain
    motor.biasprm[:3] = [0.0, 0.0, -params.motor_damping]
    # the reverse gain scales the volts toward -X (twin.simrig.motor_volts): room for it
    reach = params.voltage_limit * max(1.0, params.reverse_gain_ratio)
    motor.ctrlrange = [-reach, reach]


def _geometry(spec: mujoco.MjSpec, params: Params) -> None:
    half = params.rail_length / 2.0
    if any(g.name == "floor" for g in spec.geoms):
        spec.geom("floor").pos[2] = spec.body("rail").pos[2] - params.rod_length - FLOOR_CLEARANCE
    spec.geom("guide_shaft").size[1] = half + SHAFT_OVERHANG
    spec.geom("rack").size[0] = half
    for name, side in (("stop_left", -1.0), ("stop_right", 1.0)):
        stop = spec.geom(name)
        stop.pos[0] = side * (half + stop.size[0])  # the inner face where the rack ends
    spec.geom("rod_tube").fromto = [0, 0, 0, 0, 0, params.rod_length]
    spec.site("rod_tip").pos = [0, 0, params.rod_length]
    spec.geom("pinion").size[0] = params.pinion_radius


def build_model(params: Params, scene: bool = False, visual: bool = False) -> mujoco.MjModel:
    """Compile the rig (or the scene) for ``params``: by default the physics model of a run;
    ``visual=True`` keeps the geoms and sensors (viewer, rendering, tests)."""
    model = build_spec(params, scene, visual or scene).compile()
    assert model.joint("cart_slide").qposadr[0] == CART
    assert model.joint("rod_hinge").qposadr[0] == ROD
    return model
