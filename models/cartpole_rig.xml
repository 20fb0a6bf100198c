<!--
  Inverted pendulum on a motor-driven cart (Ciezkowski & Siemieniako, Bialystok University of
  Technology). Only the rig lives here; scene.xml adds floor, light and camera.

  Every number below is a default of controller/params.py, the one home of the numbers
  (models/README.md gives each one's source). twin/model.py writes the run's parameters into
  this structure before compiling: the masses, the friction, the motor, the joint range and the
  geometry that depends on them (the rack and the stops follow rail_length, the rod and its tip
  follow rod_length, and scene.xml's floor sits below the hanging rod's tip).
  tests/test_model.py checks this file agrees with the defaults.

  Conventions (the paper's): x = 0 is the middle of the rack, +X to the right; theta = 0 is
  upright and positive theta leans the rod toward +X (rotation about +Y).
-->
<mujoco model="cartpole_rig">
  <compiler angle="radian" autolimits="true"/>

  <!-- noslip makes the slide's dry friction (frictionloss) hold exactly instead of creeping.
       Nothing in the rig collides (the stops are joint limits), so collision is switched off;
       with one tree there is nothing for island discovery to split, so it is off too.
       The solver's warm start is off: it is state that mjSTATE_FULLPHYSICS does not hold, so
       a rollout (SimBatch, every replay of a log) started each period from none while mj_step
       (SimRig) carried it, and x_dot parted in its last bit while the cart stuck. -->
  <option timestep="0.001" gravity="0 0 -9.81" noslip_iterations="20" integrator="Euler">
    <flag contact="disable" island="disable" warmstart="disable"/>
  </option>

  <asset>
    <material name="steel" rgba="0.70 0.72 0.75 1"/>
    <material name="rack" rgba="0.25 0.25 0.28 1"/>
    <material name="stop" rgba="0.80 0.15 0.10 1"/>
    <material name="cart" rgba="0.15 0.35 0.75 1"/>
    <material name="rod" rgba="0.85 0.85 0.88 1"/>
    <material name="mark" rgba="1.00 0.80 0.00 1"/>
  </asset>

  <default>
    <!-- Visual only: no geom collides or has mass (the bodies' inertials carry the mass). -->
    <default class="rig">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
  </default>

  <worldbody>
    <!-- scene.xml's floor sits rod_length + 0.1 m below the rail, so the hanging rod clears it. -->
    <body name="rail" childclass="rig" pos="0 0 0.10">
      <geom name="guide_shaft" material="steel" type="cylinder" size="0.006 0.561"
            euler="0 1.5707963267948966 0"/>
      <geom name="rack" material="rack" type="box" size="0.486 0.006 0.005" pos="0 0.035 -0.03"/>
      <!-- Each stop's inner face at +/-rail_length/2, where the rack ends. -->
      <geom name="stop_left" material="stop" type="box" size="0.005 0.02 0.025"
            pos="-0.491 0.02 -0.01"/>
      <geom name="stop_right" material="stop" type="box" size="0.005 0.02 0.025"
            pos="0.491 0.02 -0.01"/>

      <body name="cart" childclass="rig">
        <!-- range = +/-(rail_length - cart_length)/2; the stops act on the pinion, cart_length = 0. -->
        <joint name="cart_slide" type="slide" axis="1 0 0" range="-0.486 0.486"
               solreflimit="0.004 1" frictionloss="1.22"/>
        <!-- The slide only translates the cart, so its rotational inertia never enters the
             dynamics; MuJoCo needs it positive, and 0.002 kg m^2 is about a 1.1 kg box of the
             cart's size. -->
        <inertial pos="0 0 0" mass="1.1" diaginertia="0.002 0.002 0.002"/>
        <geom name="cart_body" material="cart" type="box" size="0.06 0.04 0.025"/>
        <geom name="motor_can" material="steel" type="cylinder" size="0.018 0.03"
              pos="0 0.07 -0.005" euler="1.5707963267948966 0 0"/>
        <geom name="pinion" material="rack" type="cylinder" size="0.01 0.006" pos="0 0.035 -0.015"
              euler="1.5707963267948966 0 0"/>
        <geom name="pinion_mark" material="mark" type="box" size="0.002 0.0065 0.008"
              pos="0 0.035 -0.015"/>
        <site name="hinge_site" pos="0 -0.05 0"/>

        <body name="rod" pos="0 -0.05 0">
          <joint name="rod_hinge" type="hinge" axis="0 1 0"/>
          <!-- uniform rod about its end: I = m l^2 / 3, i.e. m l^2 / 12 about the centre. -->
          <inertial pos="0 0 0.3" mass="0.06"
                    diaginertia="0.0018 0.0018 0.00000075"/>
          <geom name="rod_tube" material="rod" type="capsule" fromto="0 0 0 0 0 0.6"
                size="0.005"/>
          <site name="rod_tip" pos="0 0 0.6"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- F = C1 u - C2 Xdot, u in volts: gain C1 (N/V), velocity bias -C2 (N s/m). -->
    <general name="motor" joint="cart_slide" gainprm="0.625" biastype="affine"
             biasprm="0 0 -2.812" ctrlrange="-24 24"/>
  </actuator>

  <!-- For tests and inspection; the runs' physics model leaves them out (twin/model.py). -->
  <sensor>
    <actuatorfrc name="motor_force" actuator="motor"/>
    <jointlimitfrc name="endstop_force" joint="cart_slide"/>
  </sensor>

  <keyframe>
    <key name="hanging" qpos="0 3.141592653589793"/>
    <key name="upright" qpos="0 0"/>
  </keyframe>
</mujoco>
