<!--
  dmcm's Unitree Go1, written from the robot's physical facts (body tree, masses,
  inertias, joint axes and ranges, collision primitives: ../shared/go1/FACTS.md §1).
  No visual meshes. Units: m, kg, kg m^2, rad. Total mass 12.743 kg.

  The 12 joints are torque-driven ("motor" actuators without limits): dmcm's PD
  controller (actors/src/go1/pd.rs) computes tau = Kp (q_des - q) - Kd qdot at every
  physics step and clips it to the task's torque limit. Leg order of qpos, qvel and
  actuators: FR, FL, RR, RL; per leg abduction (x), hip (y), knee (y).

  The scene builder (actors/src/go1/scene.rs) puts a task in this file: it replaces the
  block between the TERRAIN markers with the task's terrain, and the trunk's mass and
  centre of mass with the task's payload and COM shift. As it stands it compiles on
  flat ground at default properties.
-->
<mujoco model="dmcm_go1">
  <compiler angle="radian" autolimits="true"/>
  <!-- 0.005 s physics, 4 substeps per 0.02 s control step. Pyramidal cone and impratio 1
       are the fast settings measured stable with the Newton solver. -->
  <option timestep="0.005" integrator="Euler" cone="pyramidal" impratio="1" iterations="50" ls_iterations="20"/>
  <size memory="8M"/>

  <default>
    <default class="go1">
      <!-- Every contact but the feet is frictionless (condim 1): knees and trunk slide. -->
      <geom friction="0.6 0.005 0.0001" margin="0.001" condim="1" contype="1" conaffinity="1"/>
      <joint axis="0 1 0" damping="0.1" armature="0.01" frictionloss="0.1"/>
      <default class="abduction">
        <joint axis="1 0 0" range="-0.863 0.863"/>
      </default>
      <default class="hip">
        <joint range="-0.686 4.501"/>
      </default>
      <default class="knee">
        <joint range="-2.818 -0.888"/>
      </default>
      <default class="thigh">
        <geom type="capsule" size="0.015"/>
      </default>
      <default class="calf">
        <geom type="capsule" size="0.01"/>
      </default>
      <default class="foot">
        <!-- The terrain has priority 2, so its (randomised) friction decides foot contacts. -->
        <geom type="sphere" size="0.023" pos="0 0 -0.213" condim="3" priority="1" friction="0.8 0.02 0.01"/>
      </default>
    </default>
    <default class="terrain">
      <geom condim="3" priority="2" friction="1 0.005 0.0001" rgba="0.55 0.6 0.65 1"/>
    </default>
  </default>

  <asset>
    <!-- TERRAIN ASSETS BEGIN -->
    <!-- TERRAIN ASSETS END -->
  </asset>

  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" directional="true"/>
    <!-- TERRAIN BEGIN -->
    <geom name="floor" class="terrain" type="plane" size="50 50 0.1"/>
    <!-- TERRAIN END -->
    <body name="trunk" pos="0 0 0.445" childclass="go1">
      <freejoint name="root"/>
      <inertial pos="0.0223 0.002 -0.0005" quat="-0.00342088 0.705204 0.000106698 0.708996" mass="5.204"
                diaginertia="0.0716565 0.0630105 0.0168101"/>
      <geom name="trunk_box" type="box" size="0.125 0.04 0.057"/>
      <geom type="cylinder" size="0.058 0.125" pos="0 0.04 0" zaxis="1 0 0"/>
      <geom type="cylinder" size="0.058 0.125" pos="0 -0.04 0" zaxis="1 0 0"/>
      <geom name="head" type="box" size="0.005 0.06 0.05" pos="0.25 0 0"/>
      <geom type="capsule" size="0.009 0.035" pos="0.25 0.06 -0.01"/>
      <geom type="capsule" size="0.009 0.035" pos="0.25 -0.06 -0.01"/>
      <geom type="capsule" size="0.01 0.06" pos="0.25 0 -0.05" zaxis="0 1 0"/>
      <geom type="capsule" size="0.021 0.052" pos="0.255 0 0.0355" zaxis="0 1 0"/>
      <site name="imu" pos="0 0 0"/>

      <body name="FR_hip" pos="0.1881 -0.04675 0">
        <inertial pos="-0.0049166 0.00762615 -8.865e-05" quat="0.507341 0.514169 0.495027 0.482891" mass="0.68"
                  diaginertia="0.000734064 0.000468438 0.000398719"/>
        <joint name="FR_hip_joint" class="abduction"/>
        <geom type="cylinder" size="0.046 0.02" pos="0 -0.045 0" zaxis="0 1 0"/>
        <geom type="cylinder" size="0.031 0.02" pos="0 -0.065 0" zaxis="0 1 0"/>
        <body name="FR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.00304722 0.019315 -0.0305004" quat="0.65243 -0.0272313 0.0775126 0.753383" mass="1.009"
                    diaginertia="0.00478717 0.00460903 0.000709268"/>
          <joint name="FR_thigh_joint" class="hip"/>
          <geom class="thigh" fromto="-0.02 0 0 -0.02 0 -0.16"/>
          <geom class="thigh" fromto="0 0 0 -0.02 0 -0.1"/>
          <geom class="thigh" fromto="-0.02 0 -0.16 0 0 -0.2"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" quat="0.691246 0.00357467 0.00511118 0.722592" mass="0.195862"
                      diaginertia="0.00149767 0.00148468 3.58427e-05"/>
            <joint name="FR_calf_joint" class="knee"/>
            <geom class="calf" fromto="0 0 0 0.02 0 -0.13"/>
            <geom class="calf" fromto="0.02 0 -0.13 0 0 -0.2"/>
            <geom name="FR_foot" class="foot"/>
            <site name="FR" pos="0 0 -0.213"/>
          </body>
        </body>
      </body>

      <body name="FL_hip" pos="0.1881 0.04675 0">
        <inertial pos="-0.0049166 -0.00762615 -8.865e-05" quat="0.482891 0.495027 0.514169 0.507341" mass="0.68"
                  diaginertia="0.000734064 0.000468438 0.000398719"/>
        <joint name="FL_hip_joint" class="abduction"/>
        <geom type="cylinder" size="0.046 0.02" pos="0 0.045 0" zaxis="0 1 0"/>
        <geom type="cylinder" size="0.031 0.02" pos="0 0.065 0" zaxis="0 1 0"/>
        <body name="FL_thigh" pos="0 0.08 0">
          <inertial pos="-0.00304722 -0.019315 -0.0305004" quat="0.753383 0.0775126 -0.0272313 0.65243" mass="1.009"
                    diaginertia="0.00478717 0.00460903 0.000709268"/>
          <joint name="FL_thigh_joint" class="hip"/>
          <geom class="thigh" fromto="-0.02 0 0 -0.02 0 -0.16"/>
          <geom class="thigh" fromto="0 0 0 -0.02 0 -0.1"/>
          <geom class="thigh" fromto="-0.02 0 -0.16 0 0 -0.2"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" quat="0.691246 0.00357467 0.00511118 0.722592" mass="0.195862"
                      diaginertia="0.00149767 0.00148468 3.58427e-05"/>
            <joint name="FL_calf_joint" class="knee"/>
            <geom class="calf" fromto="0 0 0 0.02 0 -0.13"/>
            <geom class="calf" fromto="0.02 0 -0.13 0 0 -0.2"/>
            <geom name="FL_foot" class="foot"/>
            <site name="FL" pos="0 0 -0.213"/>
          </body>
        </body>
      </body>

      <body name="RR_hip" pos="-0.1881 -0.04675 0">
        <inertial pos="0.0049166 0.00762615 -8.865e-05" quat="0.495027 0.482891 0.507341 0.514169" mass="0.68"
                  diaginertia="0.000734064 0.000468438 0.000398719"/>
        <joint name="RR_hip_joint" class="abduction"/>
        <geom type="cylinder" size="0.046 0.02" pos="0 -0.045 0" zaxis="0 1 0"/>
        <geom type="cylinder" size="0.031 0.02" pos="0 -0.065 0" zaxis="0 1 0"/>
        <geom type="cylinder" size="0.046 0.02" pos="0 0 0" zaxis="0 1 0"/>
        <body name="RR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.00304722 0.019315 -0.0305004" quat="0.65243 -0.0272313 0.0775126 0.753383" mass="1.009"
                    diaginertia="0.00478717 0.00460903 0.000709268"/>
          <joint name="RR_thigh_joint" class="hip"/>
          <geom class="thigh" fromto="-0.02 0 0 -0.02 0 -0.16"/>
          <geom class="thigh" fromto="0 0 0 -0.02 0 -0.1"/>
          <geom class="thigh" fromto="-0.02 0 -0.16 0 0 -0.2"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" quat="0.691246 0.00357467 0.00511118 0.722592" mass="0.195862"
                      diaginertia="0.00149767 0.00148468 3.58427e-05"/>
            <joint name="RR_calf_joint" class="knee"/>
            <geom class="calf" fromto="0 0 0 0.02 0 -0.13"/>
            <geom class="calf" fromto="0.02 0 -0.13 0 0 -0.2"/>
            <geom name="RR_foot" class="foot"/>
            <site name="RR" pos="0 0 -0.213"/>
          </body>
        </body>
      </body>

      <body name="RL_hip" pos="-0.1881 0.04675 0">
        <inertial pos="0.0049166 -0.00762615 -8.865e-05" quat="0.514169 0.507341 0.482891 0.495027" mass="0.68"
                  diaginertia="0.000734064 0.000468438 0.000398719"/>
        <joint name="RL_hip_joint" class="abduction"/>
        <geom type="cylinder" size="0.046 0.02" pos="0 0.045 0" zaxis="0 1 0"/>
        <geom type="cylinder" size="0.031 0.02" pos="0 0.065 0" zaxis="0 1 0"/>
        <geom type="cylinder" size="0.046 0.02" pos="0 0 0" zaxis="0 1 0"/>
        <body name="RL_thigh" pos="0 0.08 0">
          <inertial pos="-0.00304722 -0.019315 -0.0305004" quat="0.753383 0.0775126 -0.0272313 0.65243" mass="1.009"
                    diaginertia="0.00478717 0.00460903 0.000709268"/>
          <joint name="RL_thigh_joint" class="hip"/>
          <geom class="thigh" fromto="-0.02 0 0 -0.02 0 -0.16"/>
          <geom class="thigh" fromto="0 0 0 -0.02 0 -0.1"/>
          <geom class="thigh" fromto="-0.02 0 -0.16 0 0 -0.2"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.00429862 0.000976676 -0.146197" quat="0.691246 0.00357467 0.00511118 0.722592" mass="0.195862"
                      diaginertia="0.00149767 0.00148468 3.58427e-05"/>
            <joint name="RL_calf_joint" class="knee"/>
            <geom class="calf" fromto="0 0 0 0.02 0 -0.13"/>
            <geom class="calf" fromto="0.02 0 -0.13 0 0 -0.2"/>
            <geom name="RL_foot" class="foot"/>
            <site name="RL" pos="0 0 -0.213"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="FR_hip" joint="FR_hip_joint"/>
    <motor name="FR_thigh" joint="FR_thigh_joint"/>
    <motor name="FR_calf" joint="FR_calf_joint"/>
    <motor name="FL_hip" joint="FL_hip_joint"/>
    <motor name="FL_thigh" joint="FL_thigh_joint"/>
    <motor name="FL_calf" joint="FL_calf_joint"/>
    <motor name="RR_hip" joint="RR_hip_joint"/>
    <motor name="RR_thigh" joint="RR_thigh_joint"/>
    <motor name="RR_calf" joint="RR_calf_joint"/>
    <motor name="RL_hip" joint="RL_hip_joint"/>
    <motor name="RL_thigh" joint="RL_thigh_joint"/>
    <motor name="RL_calf" joint="RL_calf_joint"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0.27 1 0 0 0  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8"/>
  </keyframe>
</mujoco>
