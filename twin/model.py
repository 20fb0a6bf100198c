"""Build the MuJoCo model of the rig from a :class:`~controller.params.Params`.

models/cartpole_rig.xml gives the structure and, as shipped, the default numbers; this module
writes every parameter of the run into the spec before compiling, so the parameters are the one
authority and an override always reaches the compiled model.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from controller.params import Params

MODELS = Path(__file__).resolve().parent.parent / "models"
RIG_XML = MODELS / "cartpole_rig.xml"
SCENE_XML = MODELS / "scene.xml"

#: Index of the cart slide and rod hinge in qpos/qvel (checked against the names on build).
CART, ROD = 0, 1


#: Radius of the aluminium tube, m (assumption; only its negligible spin inertia depends on it).
ROD_RADIUS = 0.005


def rod_inertia(params: Params) -> np.ndarray:
    """Principal inertia (kg m^2) of the uniform rod about its centre: m l^2 / 12 across it,
    m r^2 / 2 about its own axis (which no joint turns)."""
    m, length = params.rod_mass, params.rod_length
    across = m * length * length / 12.0
    return np.array([across, across, m * ROD_RADIUS**2 / 2.0])


def build_spec(params: Params, scene: bool = False) -> mujoco.MjSpec:
    """The rig's MjSpec with ``params`` applied (``scene`` adds floor, light and camera)."""
    spec = mujoco.MjSpec.from_file(str(SCENE_XML if scene else RIG_XML))
    opt = spec.option
    opt.timestep = params.physics_timestep
    opt.gravity = [0.0, 0.0, -params.gravity]
    opt.noslip_iterations = params.noslip_iterations

    slide = spec.joint("cart_slide")
    slide.range = [-params.x_limit, params.x_limit]
    slide.frictionloss = params.cart_friction
    slide.solref_limit = [params.endstop_timeconst, 1.0]

    cart = spec.body("cart")
    cart.mass = params.cart_mass

    rod = spec.body("rod")
    rod.mass = params.rod_mass
    rod.ipos = [0.0, 0.0, params.rod_length / 2.0]
    rod.inertia = rod_inertia(params)
    spec.geom("rod_tube").fromto = [0, 0, 0, 0, 0, params.rod_length]
    spec.site("rod_tip").pos = [0, 0, params.rod_length]
    spec.geom("pinion").size[0] = params.pinion_radius

    motor = spec.actuator("motor")
    motor.gainprm[0] = params.motor_gain
    motor.biasprm[:3] = [0.0, 0.0, -params.motor_damping]
    motor.ctrlrange = [-params.voltage_limit, params.voltage_limit]
    return spec


def build_model(params: Params, scene: bool = False) -> mujoco.MjModel:
    """Compile the rig (or the scene) for ``params``."""
    model = build_spec(params, scene).compile()
    assert model.joint("cart_slide").qposadr[0] == CART
    assert model.joint("rod_hinge").qposadr[0] == ROD
    return model
