<!--
  Unitree Go1, written for PROBE from published figures.

  Masses, inertias, body offsets, joint ranges and torque limits are the values published in
  MuJoCo Menagerie's `unitree_go1` (BSD-3-Clause; trunk 5.204 kg, hip 0.68 kg, thigh 1.009 kg,
  calf 0.1959 kg per leg; abduction +-0.863, hip -0.686..4.501, knee -2.818..-0.888 rad;
  23.7 Nm, knee 35.55 Nm). The collision geometry is PROBE's own set of primitives (a box trunk,
  capsule links, sphere feet): no meshes, so collision stays cheap.

  Collision groups: robot geoms have contype=2 conaffinity=1, so they collide with the world
  (contype=1 conaffinity=3) but never with each other.

  PD control: `position` actuators with kp/kv; the walker rewrites gains at run time
  (gainprm / biasprm), so the numbers here are only defaults.
-->
<mujoco model="go1">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="go1">
      <geom contype="2" conaffinity="1" condim="3" friction="0.8 0.02 0.01" group="3"/>
      <joint axis="0 1 0" damping="0.1" armature="0.01" frictionloss="0.1"/>
      <position kp="20" kv="0.5" forcerange="-23.7 23.7" inheritrange="1"/>
      <default class="abduction">
        <joint axis="1 0 0" range="-0.863 0.863"/>
      </default>
      <default class="hip">
        <joint range="-0.686 4.501"/>
      </default>
      <default class="knee">
        <joint range="-2.818 -0.888"/>
        <position forcerange="-35.55 35.55"/>
      </default>
      <default class="thigh_link">
        <geom type="capsule" size="0.017" fromto="0 0 -0.02 0 0 -0.19"/>
      </default>
      <default class="calf_link">
        <geom type="capsule" size="0.012" fromto="0 0 -0.02 0 0 -0.19"/>
      </default>
      <default class="foot">
        <geom type="sphere" size="0.02" pos="0 0 -0.213" condim="3" friction="0.8 0.02 0.01"/>
      </default>
      <default class="hip_link">
        <geom type="cylinder" size="0.045 0.02" quat="1 1 0 0"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="trunk" pos="0 0 0.27" childclass="go1">
      <inertial pos="0.0223 0.002 -0.0005" quat="-0.00342088 0.705204 0.000106698 0.708996" mass="5.204"
        diaginertia="0.0716565 0.0630105 0.0168101"/>
      <freejoint name="root"/>
      <geom name="trunk" type="box" size="0.19 0.075 0.057" rgba="0.2 0.2 0.2 1" group="1"/>
      <geom name="head" type="box" pos="0.225 0 0" size="0.035 0.06 0.05" rgba="0.2 0.2 0.2 1" group="1"/>
      <site name="imu" pos="0 0 0"/>

      <body name="FR_hip" pos="0.1881 -0.04675 0">
        <inertial pos="-0.0049166 0.00762615 -8.865e-05" quat="0.507341 0.514169 0.495027 0.482891" mass="0.68"
          diaginertia="0.000734064 0.000468438 0.000398719"/>
        <joint class="abduction" name="FR_hip_joint"/>
        <geom class="hip_link" pos="0 -0.045 0"/>
        <body name="FR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.00304722 0.019315 -0.0305004" quat="0.65243 -0.0272313 0.0775126 0.753383" mass="1.009"
            diaginertia="0.00478717 0.00460903 0.000709268"/>
          <joint class="hip" name="FR_thigh_joint"/>
          <geom class="thigh_link" name="FR_thigh"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" quat="0.691246 0.00357467 0.00511118 0.722592"
              mass="0.195862" diaginertia="0.00149767 0.00148468 3.58427e-05"/>
            <joint class="knee" name="FR_calf_joint"/>
            <geom class="calf_link" name="FR_calf"/>
            <geom class="foot" name="FR_foot"/>
            <site name="FR_foot" pos="0 0 -0.213" size="0.02"/>
          </body>
        </body>
      </body>

      <body name="FL_hip" pos="0.1881 0.04675 0">
        <inertial pos="-0.0049166 -0.00762615 -8.865e-05" quat="0.482891 0.495027 0.514169 0.507341" mass="0.68"
          diaginertia="0.000734064 0.000468438 0.000398719"/>
        <joint class="abduction" name="FL_hip_joint"/>
        <geom class="hip_link" pos="0 0.045 0"/>
        <body name="FL_thigh" pos="0 0.08 0">
          <inertial pos="-0.00304722 -0.019315 -0.0305004" quat="0.753383 0.0775126 -0.0272313 0.65243" mass="1.009"
            diaginertia="0.00478717 0.00460903 0.000709268"/>
          <joint class="hip" name="FL_thigh_joint"/>
          <geom class="thigh_link" name="FL_thigh"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" quat="0.691246 0.00357467 0.00511118 0.722592"
              mass="0.195862" diaginertia="0.00149767 0.00148468 3.58427e-05"/>
            <joint class="knee" name="FL_calf_joint"/>
            <geom class="calf_link" name="FL_calf"/>
            <geom class="foot" name="FL_foot"/>
            <site name="FL_foot" pos="0 0 -0.213" size="0.02"/>
          </body>
        </body>
      </body>

      <body name="RR_hip" pos="-0.1881 -0.04675 0">
        <inertial pos="0.0049166 0.00762615 -8.865e-05" quat="0.495027 0.482891 0.507341 0.514169" mass="0.68"
          diaginertia="0.000734064 0.000468438 0.000398719"/>
        <joint class="abduction" name="RR_hip_joint"/>
        <geom class="hip_link" pos="0 -0.045 0"/>
        <body name="RR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.00304722 0.019315 -0.0305004" quat="0.65243 -0.0272313 0.0775126 0.753383" mass="1.009"
            diaginertia="0.00478717 0.00460903 0.000709268"/>
          <joint class="hip" name="RR_thigh_joint"/>
          <geom class="thigh_link" name="RR_thigh"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" quat="0.691246 0.00357467 0.00511118 0.722592"
              mass="0.195862" diaginertia="0.00149767 0.00148468 3.58427e-05"/>
            <joint class="knee" name="RR_calf_joint"/>
            <geom class="calf_link" name="RR_calf"/>
            <geom class="foot" name="RR_foot"/>
            <site name="RR_foot" pos="0 0 -0.213" size="0.02"/>
          </body>
        </body>
      </body>

      <body name="RL_hip" pos="-0.1881 0.04675 0">
        <inertial pos="0.0049166 -0.00762615 -8.865e-05" quat="0.514169 0.507341 0.482891 0.495027" mass="0.68"
          diaginertia="0.000734064 0.000468438 0.000398719"/>
        <joint class="abduction" name="RL_hip_joint"/>
        <geom class="hip_link" pos="0 0.045 0"/>
        <body name="RL_thigh" pos="0 0.08 0">
          <inertial pos="-0.00304722 -0.019315 -0.0305004" quat="0.753383 0.0775126 -0.0272313 0.65243" mass="1.009"
            diaginertia="0.00478717 0.00460903 0.000709268"/>
          <joint class="hip" name="RL_thigh_joint"/>
          <geom class="thigh_link" name="RL_thigh"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" quat="0.691246 0.00357467 0.00511118 0.722592"
              mass="0.195862" diaginertia="0.00149767 0.00148468 3.58427e-05"/>
            <joint class="knee" name="RL_calf_joint"/>
            <geom class="calf_link" name="RL_calf"/>
            <geom class="foot" name="RL_foot"/>
            <site name="RL_foot" pos="0 0 -0.213" size="0.02"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position class="abduction" name="FR_hip" joint="FR_hip_joint"/>
    <position class="hip" name="FR_thigh" joint="FR_thigh_joint"/>
    <position class="knee" name="FR_calf" joint="FR_calf_joint"/>
    <position class="abduction" name="FL_hip" joint="FL_hip_joint"/>
    <position class="hip" name="FL_thigh" joint="FL_thigh_joint"/>
    <position class="knee" name="FL_calf" joint="FL_calf_joint"/>
    <position class="abduction" name="RR_hip" joint="RR_hip_joint"/>
    <position class="hip" name="RR_thigh" joint="RR_thigh_joint"/>
    <position class="knee" name="RR_calf" joint="RR_calf_joint"/>
    <position class="abduction" name="RL_hip" joint="RL_hip_joint"/>
    <position class="hip" name="RL_thigh" joint="RL_thigh_joint"/>
    <position class="knee" name="RL_calf" joint="RL_calf_joint"/>
  </actuator>

</mujoco>
