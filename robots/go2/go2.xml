<!--
  Unitree Go2, physics-only MJCF written for faultloco from the published model numbers
  (MuJoCo Menagerie unitree_go2 / Unitree go2_description URDF, BSD-3-Clause; see README.md).

  Conventions
    * qpos / qvel / ctrl order is leg-major: FL, FR, RL, RR x (hip, thigh, calf).
    * Actuators are plain torque motors (gear 1, ctrl = N*m). The PD law runs in the env.
    * Inertials are explicit on every moving body; geoms carry no mass (inertiafromgeom="false").
    * Collision set: spheres only. Robot colliders have contype 1 / conaffinity 0, so they touch the
      terrain (contype 1 / conaffinity 1) but never each other (no self-collision).
    * Each foot sphere sits on its own massless, jointless (welded) body *_foot so that per-body contact
      wrenches (cfrc_ext) separate foot contacts from shank contacts.
    * No floor: faultloco.envs.terrain adds the ground.
-->
<mujoco model="go2">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false" fusestatic="false"/>

  <option timestep="0.005" integrator="implicitfast" cone="pyramidal" impratio="1"
          iterations="10" ls_iterations="20"/>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <material name="dark" rgba="0.12 0.12 0.14 1"/>
    <material name="grey" rgba="0.67 0.69 0.77 1"/>
    <material name="metal" rgba="0.9 0.95 0.95 1"/>
  </asset>

  <default>
    <default class="go2">
      <site group="1" size="0.01" rgba="1 0.3 0.3 1"/>
      <default class="visual">
        <geom group="2" contype="0" conaffinity="0" material="grey"/>
      </default>
      <default class="collision">
        <!-- priority 1 wins over the terrain (priority 0), so a contact takes the robot geom's friction, as
             the reference's multiply-combine with a ground of 1.0 does (reference.md §1, §6: every body draws
             U(0.2, 1.25)); 1.0 is the reference's nominal material. With equal priorities MuJoCo would take the
             larger friction and condim, so a dragging knee would always get at least the ground's 1.0. -->
        <geom group="3" type="sphere" contype="1" conaffinity="0" condim="3" priority="1"
              friction="1.0 0.005 0.0001" rgba="0.8 0.3 0.3 0.4"/>
        <default class="foot">
          <!-- foot-ground contacts use these parameters (priority 1, as every robot geom).
               solref 0.02 1 = 4 physics steps of 5 ms; solimp default-stiff (see README). -->
          <geom size="0.0175" condim="3" priority="1" friction="1.0 0.02 0.01"
                solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" rgba="0.2 0.8 0.2 0.6"/>
        </default>
      </default>
      <default class="hip">
        <joint axis="1 0 0" range="-1.0472 1.0472"/>
      </default>
      <default class="front_thigh">
        <joint axis="0 1 0" range="-1.5708 3.4907"/>
      </default>
      <default class="rear_thigh">
        <joint axis="0 1 0" range="-0.5236 4.5379"/>
      </default>
      <default class="calf">
        <joint axis="0 1 0" range="-2.7227 -0.83776"/>
      </default>
      <default class="motor_hip">
        <motor gear="1" ctrllimited="true" ctrlrange="-23.7 23.7"/>
      </default>
      <default class="motor_thigh">
        <motor gear="1" ctrllimited="true" ctrlrange="-23.7 23.7"/>
      </default>
      <default class="motor_calf">
        <motor gear="1" ctrllimited="true" ctrlrange="-45.43 45.43"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" pos="0 0 0.445" childclass="go2">
      <freejoint name="root"/>
      <inertial mass="6.921" pos="0.021112 0 -0.005366"
                quat="-0.000543471 0.713435 -0.00173769 0.700719"
                diaginertia="0.107027 0.0980771 0.0244531"/>
      <geom name="trunk_visual" class="visual" type="box" size="0.1881 0.04675 0.057" material="dark"/>
      <geom name="head_visual" class="visual" type="cylinder" size="0.05 0.045" pos="0.285 0 0.01" material="dark"/>
      <geom name="base_collision" class="collision" size="0.057" pos="0 0 0"/>
      <geom name="head_collision" class="collision" size="0.05" pos="0.285 0 0.01"/>
      <geom name="head_lower_collision" class="collision" size="0.047" pos="0.293 0 -0.06"/>
      <site name="imu" pos="-0.02557 0 0.04232"/>

      <!-- ===================== FL ===================== -->
      <body name="FL_hip" pos="0.1934 0.0465 0">
        <inertial mass="0.678" pos="-0.0054 0.00194 -0.000105"
                  quat="0.497014 0.499245 0.505462 0.498237"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="FL_hip_joint" class="hip" armature="0.017504" frictionloss="0.28880" damping="0.20631"/>
        <geom name="FL_hip_visual" class="visual" type="cylinder" size="0.046 0.02" pos="0 0.08 0"
              quat="0.707107 0.707107 0 0" material="metal"/>
        <geom name="FL_hip_collision" class="collision" size="0.046" pos="0 0.08 0"/>
        <body name="FL_thigh" pos="0 0.0955 0">
          <inertial mass="1.152" pos="-0.00374 -0.0223 -0.0327"
                    quat="0.829533 0.0847635 -0.0200632 0.551623"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="FL_thigh_joint" class="front_thigh" armature="0.023366" frictionloss="0.22608" damping="0.21987"/>
          <geom name="FL_thigh_visual" class="visual" type="capsule" size="0.02" fromto="0 0 0 0 0 -0.213"/>
          <geom name="FL_thigh_collision" class="collision" size="0.017" pos="-0.015 0 -0.1955"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial mass="0.241352" pos="0.00629595 -0.000622121 -0.141417"
                      quat="0.710672 0.00154099 -0.00450087 0.703508"
                      diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="FL_calf_joint" class="calf" armature="0.037326" frictionloss="0.99288" damping="0.23435"/>
            <geom name="FL_calf_visual" class="visual" type="capsule" size="0.013" fromto="0 0 0 -0.002 0 -0.213" material="dark"/>
            <geom name="FL_calf_upper_collision" class="collision" size="0.012" pos="0.008 0 -0.06"/>
            <geom name="FL_calf_lower_collision" class="collision" size="0.011" pos="0.02 0 -0.148"/>
            <body name="FL_foot" pos="-0.002 0 -0.213">
              <geom name="FL_foot_collision" class="foot"/>
              <geom name="FL_foot_visual" class="visual" type="sphere" size="0.0175" material="dark"/>
              <site name="FL_foot"/>
            </body>
          </body>
        </body>
      </body>

      <!-- ===================== FR ===================== -->
      <body name="FR_hip" pos="0.1934 -0.0465 0">
        <inertial mass="0.678" pos="-0.0054 -0.00194 -0.000105"
                  quat="0.498237 0.505462 0.499245 0.497014"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="FR_hip_joint" class="hip" armature="0.022363" frictionloss="0.21979" damping="0.24403"/>
        <geom name="FR_hip_visual" class="visual" type="cylinder" size="0.046 0.02" pos="0 -0.08 0"
              quat="0.707107 0.707107 0 0" material="metal"/>
        <geom name="FR_hip_collision" class="collision" size="0.046" pos="0 -0.08 0"/>
        <body name="FR_thigh" pos="0 -0.0955 0">
          <inertial mass="1.152" pos="-0.00374 0.0223 -0.0327"
                    quat="0.551623 -0.0200632 0.0847635 0.829533"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="FR_thigh_joint" class="front_thigh" armature="0.021545" frictionloss="0.24338" damping="0.19835"/>
          <geom name="FR_thigh_visual" class="visual" type="capsule" size="0.02" fromto="0 0 0 0 0 -0.213"/>
          <geom name="FR_thigh_collision" class="collision" size="0.017" pos="-0.015 0 -0.1955"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial mass="0.241352" pos="0.00629595 0.000622121 -0.141417"
                      quat="0.703508 -0.00450087 0.00154099 0.710672"
                      diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="FR_calf_joint" class="calf" armature="0.038475" frictionloss="0.47193" damping="0.25368"/>
            <geom name="FR_calf_visual" class="visual" type="capsule" size="0.013" fromto="0 0 0 -0.002 0 -0.213" material="dark"/>
            <geom name="FR_calf_upper_collision" class="collision" size="0.013" pos="0.01 0 -0.06"/>
            <geom name="FR_calf_lower_collision" class="collision" size="0.011" pos="0.02 0 -0.148"/>
            <body name="FR_foot" pos="-0.002 0 -0.213">
              <geom name="FR_foot_collision" class="foot"/>
              <geom name="FR_foot_visual" class="visual" type="sphere" size="0.0175" material="dark"/>
              <site name="FR_foot"/>
            </body>
          </body>
        </body>
      </body>

      <!-- ===================== RL ===================== -->
      <body name="RL_hip" pos="-0.1934 0.0465 0">
        <inertial mass="0.678" pos="0.0054 0.00194 -0.000105"
                  quat="0.505462 0.498237 0.497014 0.499245"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="RL_hip_joint" class="hip" armature="0.020267" frictionloss="0.17031" damping="0.25019"/>
        <geom name="RL_hip_visual" class="visual" type="cylinder" size="0.046 0.02" pos="0 0.08 0"
              quat="0.707107 0.707107 0 0" material="metal"/>
        <geom name="RL_hip_collision" class="collision" size="0.046" pos="0 0.08 0"/>
        <body name="RL_thigh" pos="0 0.0955 0">
          <inertial mass="1.152" pos="-0.00374 -0.0223 -0.0327"
                    quat="0.829533 0.0847635 -0.0200632 0.551623"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="RL_thigh_joint" class="rear_thigh" armature="0.024586" frictionloss="0.17484" damping="0.24067"/>
          <geom name="RL_thigh_visual" class="visual" type="capsule" size="0.02" fromto="0 0 0 0 0 -0.213"/>
          <geom name="RL_thigh_collision" class="collision" size="0.017" pos="-0.015 0 -0.1955"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial mass="0.241352" pos="0.00629595 -0.000622121 -0.141417"
                      quat="0.710672 0.00154099 -0.00450087 0.703508"
                      diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="RL_calf_joint" class="calf" armature="0.035161" frictionloss="1.00000" damping="0.46991"/>
            <geom name="RL_calf_visual" class="visual" type="capsule" size="0.013" fromto="0 0 0 -0.002 0 -0.213" material="dark"/>
            <geom name="RL_calf_upper_collision" class="collision" size="0.013" pos="0.01 0 -0.06"/>
            <geom name="RL_calf_lower_collision" class="collision" size="0.011" pos="0.02 0 -0.148"/>
            <body name="RL_foot" pos="-0.002 0 -0.213">
              <geom name="RL_foot_collision" class="foot"/>
              <geom name="RL_foot_visual" class="visual" type="sphere" size="0.0175" material="dark"/>
              <site name="RL_foot"/>
            </body>
          </body>
        </body>
      </body>

      <!-- ===================== RR ===================== -->
      <body name="RR_hip" pos="-0.1934 -0.0465 0">
        <inertial mass="0.678" pos="0.0054 -0.00194 -0.000105"
                  quat="0.499245 0.497014 0.498237 0.505462"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="RR_hip_joint" class="hip" armature="0.021125" frictionloss="0.27570" damping="0.29486"/>
        <geom name="RR_hip_visual" class="visual" type="cylinder" size="0.046 0.02" pos="0 -0.08 0"
              quat="0.707107 0.707107 0 0" material="metal"/>
        <geom name="RR_hip_collision" class="collision" size="0.046" pos="0 -0.08 0"/>
        <body name="RR_thigh" pos="0 -0.0955 0">
          <inertial mass="1.152" pos="-0.00374 0.0223 -0.0327"
                    quat="0.551623 -0.0200632 0.0847635 0.829533"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="RR_thigh_joint" class="rear_thigh" armature="0.020763" frictionloss="0.26836" damping="0.22590"/>
          <geom name="RR_thigh_visual" class="visual" type="capsule" size="0.02" fromto="0 0 0 0 0 -0.213"/>
          <geom name="RR_thigh_collision" class="collision" size="0.017" pos="-0.015 0 -0.1955"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial mass="0.241352" pos="0.00629595 0.000622121 -0.141417"
                      quat="0.703508 -0.00450087 0.00154099 0.710672"
                      diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="RR_calf_joint" class="calf" armature="0.036424" frictionloss="0.74791" damping="0.21030"/>
            <geom name="RR_calf_visual" class="visual" type="capsule" size="0.013" fromto="0 0 0 -0.002 0 -0.213" material="dark"/>
            <geom name="RR_calf_upper_collision" class="collision" size="0.013" pos="0.01 0 -0.06"/>
            <geom name="RR_calf_lower_collision" class="collision" size="0.011" pos="0.02 0 -0.148"/>
            <body name="RR_foot" pos="-0.002 0 -0.213">
              <geom name="RR_foot_collision" class="foot"/>
              <geom name="RR_foot_visual" class="visual" type="sphere" size="0.0175" material="dark"/>
              <site name="RR_foot"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="FL_hip" joint="FL_hip_joint" class="motor_hip"/>
    <motor name="FL_thigh" joint="FL_thigh_joint" class="motor_thigh"/>
    <motor name="FL_calf" joint="FL_calf_joint" class="motor_calf"/>
    <motor name="FR_hip" joint="FR_hip_joint" class="motor_hip"/>
    <motor name="FR_thigh" joint="FR_thigh_joint" class="motor_thigh"/>
    <motor name="FR_calf" joint="FR_calf_joint" class="motor_calf"/>
    <motor name="RL_hip" joint="RL_hip_joint" class="motor_hip"/>
    <motor name="RL_thigh" joint="RL_thigh_joint" class="motor_thigh"/>
    <motor name="RL_calf" joint="RL_calf_joint" class="motor_calf"/>
    <motor name="RR_hip" joint="RR_hip_joint" class="motor_hip"/>
    <motor name="RR_thigh" joint="RR_thigh_joint" class="motor_thigh"/>
    <motor name="RR_calf" joint="RR_calf_joint" class="motor_calf"/>
  </actuator>

  <sensor>
    <accelerometer name="imu_acc" site="imu"/>
    <gyro name="imu_gyro" site="imu"/>
  </sensor>

  <keyframe>
    <key name="home"
         qpos="0 0 0.30 1 0 0 0  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8  0 0.9 -1.8"
         ctrl="0 0 0  0 0 0  0 0 0  0 0 0"/>
  </keyframe>
</mujoco>
