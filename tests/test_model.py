"""The MJCF model: it loads cleanly, agrees with the parameters, and its physics is the rig's."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from controller.lqr import analytic_linearisation
from controller.params import Params
from twin.linearise import mujoco_linearisation
from twin.model import CART, RIG_XML, ROD, SCENE_XML, build_model


def _warnings(data: mujoco.MjData) -> list[int]:
    return [w.number for w in data.warning]


@pytest.mark.parametrize("path", [RIG_XML, SCENE_XML])
def test_plain_mujoco_loads_and_steps_without_warnings(path):
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    data.qpos[ROD] = 3.0
    data.ctrl[0] = 10.0
    mujoco.mj_step(model, data, 5000)
    assert not any(_warnings(data)), _warnings(data)
    assert np.isfinite(data.qpos).all()


def test_every_element_is_named():
    model = mujoco.MjModel.from_xml_path(str(SCENE_XML))
    for kind, count in [
        ("body", model.nbody),
        ("joint", model.njnt),
        ("geom", model.ngeom),
        ("actuator", model.nu),
        ("sensor", model.nsensor),
    ]:
        for i in range(1 if kind == "body" else 0, count):
            assert getattr(model, kind)(i).name, f"{kind} {i} has no name"


def test_shipped_xml_agrees_with_the_default_parameters():
    """The standalone XML and Params must not drift apart (Params is the one authority)."""
    plain = mujoco.MjModel.from_xml_path(str(RIG_XML))
    built = build_model(Params())
    for field in [
        "body_mass",
        "body_ipos",
        "body_inertia",
        "jnt_range",
        "dof_frictionloss",
        "actuator_gainprm",
        "actuator_biasprm",
        "actuator_ctrlrange",
        "jnt_solref",
    ]:
        np.testing.assert_allclose(
            getattr(plain, field), getattr(built, field), rtol=1e-12, atol=1e-15, err_msg=field
        )
    assert plain.opt.timestep == built.opt.timestep
    assert plain.opt.noslip_iterations == built.opt.noslip_iterations


def test_rod_is_a_uniform_rod_about_its_end():
    p = Params()
    model = build_model(p)
    rod = model.body("rod")
    inertia_about_hinge = rod.inertia[1] + rod.mass[0] * rod.ipos[2] ** 2
    assert inertia_about_hinge == pytest.approx(p.rod_mass * p.rod_length**2 / 3, rel=1e-12)
    assert rod.ipos[2] == pytest.approx(p.rod_length / 2)
    assert model.body("cart").mass[0] == pytest.approx(1.1)


def test_positive_theta_leans_toward_plus_x():
    model = build_model(Params(), visual=True)
    data = mujoco.MjData(model)
    data.qpos[ROD] = 0.2
    mujoco.mj_forward(model, data)
    tip, hinge = data.site("rod_tip").xpos, data.site("hinge_site").xpos
    assert tip[0] - hinge[0] == pytest.approx(0.6 * math.sin(0.2), rel=1e-9)
    assert tip[2] - hinge[2] == pytest.approx(0.6 * math.cos(0.2), rel=1e-9)


def test_overrides_reach_the_compiled_model():
    p = Params(
        cart_friction=0.4,
        cart_mass=1.5,
        rod_length=0.5,
        motor_gain=0.7,
        motor_damping=3.0,
        voltage_limit=12.0,
        rail_length=0.8,
        physics_timestep=0.0005,
        gravity=9.80665,
    )
    model = build_model(p)
    assert model.dof_frictionloss[CART] == 0.4
    assert model.body("cart").mass[0] == 1.5
    assert model.body("rod").ipos[2] == pytest.approx(0.25)
    assert model.actuator("motor").gainprm[0] == 0.7
    assert model.actuator("motor").biasprm[2] == -3.0
    np.testing.assert_array_equal(model.actuator("motor").ctrlrange, [-12.0, 12.0])
    np.testing.assert_allclose(model.joint("cart_slide").range, [-0.4, 0.4])
    assert model.opt.timestep == 0.0005
    assert model.opt.gravity[2] == -9.80665


def test_actuator_force_is_c1_u_minus_c2_xdot():
    p = Params(cart_friction=0.0)
    model = build_model(p, visual=True)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(20):
        u, v = rng.uniform(-30, 30), rng.uniform(-2, 2)
        data.ctrl[0], data.qvel[CART] = u, v
        mujoco.mj_forward(model, data)
        expected = p.motor_gain * np.clip(u, -24, 24) - p.motor_damping * v
        assert data.actuator_force[0] == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert data.sensor("motor_force").data[0] == pytest.approx(expected, rel=1e-12)


def _push(p: Params, force: float, seconds: float = 2.0) -> tuple[np.ndarray, float]:
    """Push the cart (rod hanging at rest) with ``force`` N; return x(t) and max |x_dot|."""
    model = build_model(p)
    data = mujoco.MjData(model)
    data.qpos[ROD] = math.pi
    data.ctrl[0] = force / p.motor_gain
    xs, vmax = [], 0.0
    for _ in range(round(seconds / p.physics_timestep)):
        mujoco.mj_step(model, data)
        xs.append(data.qpos[CART])
        vmax = max(vmax, abs(data.qvel[CART]))
    return np.array(xs), vmax


def test_stiction_holds_below_the_friction_level():
    p = Params()
    xs, vmax = _push(p, 0.8 * p.cart_friction)
    assert vmax < 1e-5, f"cart crept at {vmax:.2e} m/s under 80 % of the friction level"
    assert abs(xs[-1]) < 1e-6, f"cart crept {xs[-1] * 1e3:.4f} mm in 2 s"


def test_stiction_breaks_away_above_the_friction_level():
    p = Params()
    xs, vmax = _push(p, 1.2 * p.cart_friction)
    # With net force 0.2 F_c the cart tends to 0.2 F_c / C2 (plus the rod's sway).
    terminal = 0.2 * p.cart_friction / p.motor_damping
    assert xs[-1] > 0.05, f"cart moved only {xs[-1] * 1e3:.2f} mm under 120 % of friction"
    assert vmax == pytest.approx(terminal, rel=0.25)


def test_plain_frictionloss_would_creep():
    """Why noslip is on: without it the same 80 % push creeps measurably."""
    p = Params(noslip_iterations=0)
    xs, vmax = _push(p, 0.8 * p.cart_friction)
    assert vmax > 1e-5


def test_end_stops_bound_the_travel():
    p = Params(cart_friction=0.0)
    model = build_model(p, visual=True)
    data = mujoco.MjData(model)
    data.qpos[ROD] = math.pi
    data.ctrl[0] = 24.0
    peak = 0.0
    for _ in range(3000):
        mujoco.mj_step(model, data)
        peak = max(peak, data.qpos[CART])
    assert peak > p.x_limit - 0.005, "full voltage for 3 s should reach the stop"
    assert peak < p.x_limit + 0.005, f"the stop let the cart through to {peak:.4f} m"
    assert data.sensor("endstop_force").data[0] != 0.0
    assert not any(_warnings(data))


def test_linearised_twin_matches_eq7_and_eq9():
    p = Params()
    A, B = mujoco_linearisation(p)
    A_ref, B_ref = analytic_linearisation(p)
    nz = np.abs(A_ref) > 1e-12
    np.testing.assert_array_equal(np.abs(A) > 1e-6, nz)
    np.testing.assert_allclose(A[nz], A_ref[nz], rtol=1e-9)
    nzb = np.abs(B_ref) > 1e-12
    np.testing.assert_allclose(B[nzb], B_ref[nzb], rtol=1e-9)
    np.testing.assert_allclose(B[~nzb], 0.0, atol=1e-6)


def test_params_dataclass_fields_all_have_sources():
    for f in dataclasses.fields(Params):
        assert f.metadata["unit"] and f.metadata["source"], f.name


@pytest.mark.parametrize("rail_length, cart_length", [(0.972, 0.0), (0.8, 0.0), (0.8, 0.1)])
def test_stops_and_rack_follow_the_rail_length(rail_length, cart_length):
    """The stops' inner faces sit where the rack ends (+/-rail_length/2), so the cart's edge
    meets them when its centre reaches the joint limit +/-x_limit."""
    p = Params(rail_length=rail_length, cart_length=cart_length)
    model = build_model(p, visual=True)
    for name, side in (("stop_left", -1), ("stop_right", 1)):
        stop = model.geom(name)
        inner = stop.pos[0] - side * stop.size[0]
        assert inner == pytest.approx(side * rail_length / 2, abs=1e-12)
    assert model.geom("rack").size[0] == pytest.approx(rail_length / 2, abs=1e-12)
    np.testing.assert_allclose(
        model.joint("cart_slide").range,
        [-(rail_length - cart_length) / 2, (rail_length - cart_length) / 2],
        atol=1e-12,
    )


@pytest.mark.parametrize("rod_length", [0.6, 0.9])
def test_the_hanging_rods_tip_clears_the_floor(rod_length):
    model = build_model(Params(rod_length=rod_length), scene=True)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("hanging").id)
    mujoco.mj_forward(model, data)
    assert data.site("rod_tip").xpos[2] > model.geom("floor").pos[2] + 0.05
    assert data.qpos[ROD] == math.pi


def test_keyframes_hang_and_stand_the_rod():
    model = build_model(Params(), visual=True)
    data = mujoco.MjData(model)
    for key, up in (("hanging", -1.0), ("upright", 1.0)):
        mujoco.mj_resetDataKeyframe(model, data, model.key(key).id)
        mujoco.mj_forward(model, data)
        tip, hinge = data.site("rod_tip").xpos, data.site("hinge_site").xpos
        assert tip[2] - hinge[2] == pytest.approx(up * 0.6, abs=1e-12)


def test_the_runs_physics_model_gives_the_visual_models_trajectory_bit_for_bit():
    """Leaving out the geoms and sensors changes nothing but speed."""
    p = Params()
    trajectories = []
    for visual in (True, False):
        model = build_model(p, visual=visual)
        data = mujoco.MjData(model)
        data.qpos[:] = [0.0, 0.1]
        out = []
        for k in range(400):
            data.ctrl[0] = 6.0 * math.sin(k / 20.0)
            mujoco.mj_step(model, data, 5)
            out.append([*data.qpos, *data.qvel])
        trajectories.append(np.array(out))
    assert model.ngeom == 0 and model.nsensor == 0
    assert (trajectories[0] == trajectories[1]).all()
