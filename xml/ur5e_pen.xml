<!--
  UR5e + simplified Robotiq 2F-85 + spring-loaded pen over a drawing table: the Stroker's scene.

  Written for ddhrl from published numbers (no third-party model files):
  * Kinematics: Universal Robots' published DH parameters for the UR5e (d1 = 0.1625,
    a2 = -0.425, a3 = -0.3922, d4 = 0.1333, d5 = 0.0997, d6 = 0.0996,
    alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]). Body i is DH frame i-1 turned by joint i about its z
    axis, so each body's pos/quat below is the previous link's fixed part Tz(d) Tx(a) Rx(alpha)
    and every hinge is about the body's z axis (ddhrl.stroker.robot computes the chain from this
    model; tests/test_scene.py checks it against UR's DH table to 1e-6 m).
  * Dynamics: link masses and centres of mass from the same UR publication (link 1..6:
    3.761, 8.058, 2.846, 1.37, 1.3, 0.365 kg; the centres of mass are given there in DH frame
    i and are re-expressed here in body coordinates). UR gives no inertia tensors: each link's
    is that of a solid cylinder of its size. The 2F-85 (0.925 kg, datasheet) and the pen case
    are lumped into wrist_3's inertial (parallel-axis sum).
  * Servos: position actuators with force limits of the UR5e joint sizes (size 3: base,
    shoulder, elbow, 150 Nm; size 1: wrists, 28 Nm), kp and kv giving a 20 Hz critically
    damped joint at the drawing poses' reflected inertia (settles a 0.1 rad step within a
    0.2 s stroke despite the torque limits), and armature = rotor inertia x gear ratio^2
    (101:1 harmonic drives; our estimates of the rotors: 1.3e-5 and 4e-6 kg m^2 -> 0.13 and
    0.04 kg m^2) plus light viscous joint damping for gear friction. The real controller compensates the links' weight
    with its dynamic model; perfect compensation (gravcomp="1" on every body) would cancel
    gravity exactly, so gravity is simply disabled (see <option>), which also removes
    gravcomp's per-body Jacobians from every step. The only part it leaves out is the 10 g
    pen slider (0.1 N against a 200 N/m spring: 0.5 mm sag).
  * Pen: a slide joint along the pen axis, positive = pushed into its case, a 200 N/m spring
    (3 N at the full 1.5 cm travel, a typical spring-mounted pen holder) with light damping.
    It has no joint limit: a pen pushed past its travel means the case is on the paper, which
    the env flags as unsafe and resets, so the stop is never simulated (one constraint less).

  Speed (MJX): the only colliding pair is the pen-tip sphere (contype 1) against the drawing
  surface plane (conaffinity 1); every other geom is visual (contype = conaffinity = 0 by
  default below). Table and link clearance are checked by the env from forward kinematics
  instead of by collision geoms. Solver: Newton, iterations=2, ls_iterations=4, converged for
  one contact and a 7-dof tree (tests/test_scene.py checks it against a 100-iteration solve).
  One iteration would halve MJX's step at small batches (H200, 1,024 envs: 1.73M -> 3.43M
  physics steps/s) and moves the tip by only 0.001 mm in ordinary strokes, but lets a pen
  pressed past its travel sink millimetres into the paper (tests/test_deploy.py's raised
  surface), so two stay; one line-search iteration would be 5.7 mm off.
  Explicit Euler at 2 ms with eulerdamp off: joint damping and servo kv are small enough for
  the explicit update (2 zeta omega dt = 0.5, omega dt = 0.25), so the implicit damping solve
  is not needed.
  experiments/bench_mjx.py overrides each of these to measure what they cost.
-->
<mujoco model="ur5e_pen">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>

  <option timestep="0.002" integrator="Euler" solver="Newton" iterations="2" ls_iterations="4"
          cone="pyramidal">
    <flag eulerdamp="disable" gravity="disable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0" group="1" rgba="0.7 0.72 0.75 1"/>
    <default class="size3">
      <joint armature="0.13" damping="2"/>
      <position forcerange="-150 150"/>
    </default>
    <default class="size1">
      <joint armature="0.04" damping="0.2"/>
      <position forcerange="-28 28"/>
    </default>
    <default class="cap">
      <geom rgba="0.16 0.35 0.55 1"/>
    </default>
    <default class="gripper">
      <geom rgba="0.12 0.12 0.12 1"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.45 0.35"
             rgb2="0.5 0.4 0.3" width="256" height="256"/>
    <material name="wood" texture="grid" texrepeat="4 4"/>
  </asset>

  <worldbody>
    <light name="top" pos="0 0.4 1.5" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <camera name="overview" pos="0.9 1.1 0.8" xyaxes="-0.77 0.64 0 -0.3 -0.36 0.88"/>
    <camera name="paper" pos="0 0.5 0.9" xyaxes="1 0 0 0 1 0"/>

    <!-- Drawing surface: the only collision partner of the pen tip, at the paper's top
         (z = arms.SURFACE_Z = 0). A plane is MJX's cheapest collision (sphere-plane); it is
         invisible, the table and the paper below show where it is. -->
    <geom name="surface" type="plane" size="0.5 0.5 0.01" rgba="0 0 0 0" conaffinity="1"/>
    <!-- Workbench (visual) under 0.2 mm paper: the 21 x 21 cm drawing area centred at
         arms.UR5E.drawing_centre. The camera "paper" sees it as the Commander's canvas (image x =
         world +x, image up = world +y). -->
    <geom name="table_top" type="box" pos="0 0.3 -0.0202" size="0.5 0.5 0.02" material="wood"/>
    <geom name="paper" type="box" pos="0 0.5 -0.0001" size="0.105 0.105 0.0001"
          rgba="1 1 1 1"/>

    <body name="base" pos="0 0 0">
      <geom name="base" type="cylinder" fromto="0 0 0 0 0 0.09" size="0.075" class="cap"/>

      <body name="shoulder_link" pos="0 0 0">
        <inertial mass="3.761" pos="0 -0.00193 0.13689" diaginertia="0.01044 0.00677 0.01044"/>
        <joint name="shoulder_pan" axis="0 0 1" range="-6.283185 6.283185" class="size3"/>
        <geom type="cylinder" fromto="0 0 0.09 0 0 0.16" size="0.06"/>
        <geom type="cylinder" fromto="0 0.06 0.1625 0 -0.075 0.1625" size="0.06" class="cap"/>

        <body name="upper_arm_link" pos="0 0 0.1625" quat="0.70710678 0.70710678 0 0">
          <inertial mass="8.058" pos="-0.2125 0 0.11336" diaginertia="0.0145 0.12854 0.12854"/>
          <joint name="shoulder_lift" axis="0 0 1" range="-6.283185 6.283185" class="size3"/>
          <geom type="capsule" fromto="-0.05 0 0.12 -0.375 0 0.12" size="0.054"/>
          <geom type="cylinder" fromto="-0.425 0 0.05 -0.425 0 0.17" size="0.05" class="cap"/>

          <body name="forearm_link" pos="-0.425 0 0">
            <inertial mass="2.846" pos="-0.2422 0 0.0265" diaginertia="0.00228 0.03758 0.03758"/>
            <joint name="elbow" axis="0 0 1" range="-3.141593 3.141593" class="size3"/>
            <geom type="capsule" fromto="-0.04 0 0.02 -0.36 0 0.02" size="0.04"/>
            <geom type="cylinder" fromto="-0.3922 0 -0.02 -0.3922 0 0.09" size="0.04" class="cap"/>

            <body name="wrist_1_link" pos="-0.3922 0 0">
              <inertial mass="1.37" pos="0 -0.01634 0.1315" diaginertia="0.00234 0.00139 0.00234"/>
              <joint name="wrist_1" axis="0 0 1" range="-6.283185 6.283185" class="size1"/>
              <geom type="cylinder" fromto="0 0 0.09 0 0 0.135" size="0.04"/>
              <geom type="cylinder" fromto="0 0.04 0.1333 0 -0.05 0.1333" size="0.045" class="cap"/>

              <body name="wrist_2_link" pos="0 0 0.1333" quat="0.70710678 0.70710678 0 0">
                <inertial mass="1.3" pos="0 0.01634 0.0979" diaginertia="0.00222 0.00132 0.00222"/>
                <joint name="wrist_2" axis="0 0 1" range="-6.283185 6.283185" class="size1"/>
                <geom type="cylinder" fromto="0 0 0.045 0 0 0.06" size="0.04"/>
                <geom type="cylinder" fromto="0 -0.05 0.0997 0 0.04 0.0997" size="0.045"
                      class="cap"/>

                <body name="wrist_3_link" pos="0 0 0.0997" quat="0.70710678 -0.70710678 0 0">
                  <!-- wrist 3 (0.365 kg) + 2F-85 (0.925 kg) + pen case (0.015 kg). -->
                  <inertial mass="1.305" pos="0 0 0.14347" diaginertia="0.002765 0.003045 0.001204"/>
                  <joint name="wrist_3" axis="0 0 1" range="-6.283185 6.283185" class="size1"/>
                  <geom type="cylinder" fromto="0 0 0.05 0 0 0.0996" size="0.0315"/>
                  <site name="flange" pos="0 0 0.0996" size="0.005"/>

                  <!-- Robotiq 2F-85, visual primitives, fingers closed along the flange x
                       axis on the pen case: coupling, palm, knuckles, finger pads (the
                       fingertips end 0.15 m out from the flange: the site "fingertips", a
                       safety point of ddhrl.stroker.arms.UR5E). -->
                  <site name="fingertips" pos="0 0 0.2496" size="0.004"/>
                  <geom type="cylinder" fromto="0 0 0.0996 0 0 0.1106" size="0.0375"
                        class="gripper"/>
                  <geom type="box" pos="0 0 0.1506" size="0.0425 0.03 0.04" class="gripper"/>
                  <geom type="capsule" fromto="0.035 0 0.1906 0.017 0 0.2196" size="0.008"
                        class="gripper"/>
                  <geom type="capsule" fromto="-0.035 0 0.1906 -0.017 0 0.2196" size="0.008"
                        class="gripper"/>
                  <geom type="box" pos="0.0135 0 0.2196" size="0.006 0.011 0.03" class="gripper"/>
                  <geom type="box" pos="-0.0135 0 0.2196" size="0.006 0.011 0.03"
                        class="gripper"/>
                  <!-- Pen case, 9 cm long, ending 0.19 m out from the flange. -->
                  <geom name="pen_case" type="cylinder" fromto="0 0 0.1996 0 0 0.2896"
                        size="0.0075" rgba="0.85 0.2 0.15 1"/>

                  <!-- The pen slides along the flange z axis; at qpos 0 its tip sticks out
                       arms.PEN_TRAVEL = 1.5 cm past the case, arms.UR5E.tip_offset = 0.205
                       m from the flange. -->
                  <body name="pen" pos="0 0 0.2896">
                    <inertial mass="0.01" pos="0 0 -0.025" diaginertia="5e-6 5e-6 1e-7"/>
                    <joint name="pen_slide" type="slide" axis="0 0 -1" stiffness="200"
                           damping="1.5"/>
                    <geom type="capsule" fromto="0 0 -0.07 0 0 0.006" size="0.004"
                          rgba="0.9 0.9 0.9 1"/>
                    <geom type="cylinder" fromto="0 0 0 0 0 0.0145" size="0.0015"
                          rgba="0.1 0.1 0.1 1"/>
                    <!-- Ball tip. solref 0.004 (2 time steps, MuJoCo's stable minimum) and
                         solimp up to 0.99 let it sink ~0.3 mm into the paper per newton of pen
                         force (about the give of paper on a desk); the default solref 0.02
                         sinks it 0.7 mm. -->
                    <geom name="pen_tip" type="sphere" pos="0 0 0.0145" size="0.0005"
                          contype="1" condim="3" friction="0.3 0.005 0.0001"
                          solref="0.004 1" solimp="0.95 0.99 0.001" rgba="0.1 0.1 0.1 1"/>
                    <site name="pen_tip" pos="0 0 0.015" size="0.001"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- kp = I w^2, kv = 2 I w with w = 2 pi 20 Hz and I the joint's reflected inertia at the
         initial poses (1.1, 1.6, 1.25, 0.10, 0.073, 0.041 kg m^2 with armature). ctrlrange =
         joint range: like the UR controller, the servo never targets past a limit. -->
    <position name="shoulder_pan" joint="shoulder_pan" class="size3" kp="17000" kv="280"
              ctrlrange="-6.283185 6.283185"/>
    <position name="shoulder_lift" joint="shoulder_lift" class="size3" kp="25000" kv="400"
              ctrlrange="-6.283185 6.283185"/>
    <position name="elbow" joint="elbow" class="size3" kp="20000" kv="310"
              ctrlrange="-3.141593 3.141593"/>
    <position name="wrist_1" joint="wrist_1" class="size1" kp="1600" kv="25"
              ctrlrange="-6.283185 6.283185"/>
    <position name="wrist_2" joint="wrist_2" class="size1" kp="1150" kv="18"
              ctrlrange="-6.283185 6.283185"/>
    <position name="wrist_3" joint="wrist_3" class="size1" kp="650" kv="10"
              ctrlrange="-6.283185 6.283185"/>
  </actuator>
</mujoco>
