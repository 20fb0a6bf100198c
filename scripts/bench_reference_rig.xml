<!--
  The bench's frozen reference (scripts/bench.py): the rig's physics model as the twin compiled
  it before issue #11 (models/cartpole_rig.xml with the default parameters applied, saved by
  MjSpec.to_xml). Physics alone on this model is the speed every closed-loop row is compared
  with. Do not edit: it is a measuring stick, not a model of the rig.
-->
<mujoco model="cartpole_rig">
  <compiler angle="radian"/>

  <option timestep="0.001" noslip_iterations="20">
    <flag contact="disable"/>
  </option>

  <default>
    <default class="rig">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
      <default class="steel">
        <geom rgba="0.7 0.72 0.75 1"/>
      </default>
      <default class="rack">
        <geom rgba="0.25 0.25 0.28 1"/>
      </default>
      <default class="stop">
        <geom rgba="0.8 0.15 0.1 1"/>
      </default>
      <default class="cart">
        <geom rgba="0.15 0.35 0.75 1"/>
      </default>
      <default class="rod">
        <geom rgba="0.85 0.85 0.88 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="rail" childclass="rig" pos="0 0 0.1">
      <geom name="guide_shaft" class="steel" size="0.006 0.56" quat="0.707107 0 0.707107 0" type="cylinder"/>
      <geom name="rack" class="rack" size="0.486 0.006 0.005" pos="0 0.035 -0.03" type="box"/>
      <geom name="stop_left" class="stop" size="0.005 0.02 0.025" pos="-0.491 0.02 -0.01" type="box"/>
      <geom name="stop_right" class="stop" size="0.005 0.02 0.025" pos="0.491 0.02 -0.01" type="box"/>
      <body name="cart">
        <inertial pos="0 0 0" mass="1.1" diaginertia="0.002 0.002 0.002"/>
        <joint name="cart_slide" type="slide" solreflimit="0.004" range="-0.486 0.486" frictionloss="1.22" axis="1 0 0"/>
        <geom name="cart_body" class="cart" size="0.06 0.04 0.025" type="box"/>
        <geom name="motor_can" class="steel" size="0.018 0.03" pos="0 0.07 -0.005" quat="0.707107 0.707107 0 0" type="cylinder"/>
        <geom name="pinion" class="rack" size="0.01 0.006" pos="0 0.035 -0.015" quat="0.707107 0.707107 0 0" type="cylinder"/>
        <geom name="pinion_mark" class="stop" size="0.002 0.0065 0.008" pos="0 0.035 -0.015" type="box"/>
        <site name="hinge_site" pos="0 -0.05 0"/>
        <body name="rod" pos="0 -0.05 0">
          <inertial pos="0 0 0.3" mass="0.06" diaginertia="0.0017999999999999997 0.0017999999999999997 7.5e-07"/>
          <joint name="rod_hinge" axis="0 1 0"/>
          <geom name="rod_tube" class="rod" size="0.005 0.3" pos="0 0 0.3" quat="0 1 0 0" type="capsule"/>
          <site name="rod_tip" pos="0 0 0.6"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="motor" joint="cart_slide" ctrlrange="-24 24" biastype="affine" gainprm="0.625" biasprm="0 0 -2.812"/>
  </actuator>

  <sensor>
    <jointpos joint="cart_slide" name="cart_x"/>
    <jointvel joint="cart_slide" name="cart_xdot"/>
    <jointpos joint="rod_hinge" name="rod_theta"/>
    <jointvel joint="rod_hinge" name="rod_thetadot"/>

    <actuatorfrc actuator="motor" name="motor_force"/>
    <jointlimitfrc joint="cart_slide" name="endstop_force"/>
  </sensor>
</mujoco>
