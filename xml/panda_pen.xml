<!--
  Franka Emika Panda + pen holder + spring-loaded pen over a drawing table: the Panda Stroker's
  scene, written like ur5e_pen.xml (whose header says why each solver setting is what it is).

  Written for ddhrl from published numbers (no third-party model files):
  * Kinematics: Franka's modified (Craig) Denavit-Hartenberg parameters, from the Franka Control
    Interface documentation ("Robot and interface specifications"): a = [0, 0, 0, 0.0825,
    -0.0825, 0, 0.088], d = [0.333, 0, 0.316, 0, 0.384, 0, 0], alpha = [0, -pi/2, pi/2, pi/2,
    -pi/2, pi/2, pi/2], flange d = 0.107; link i is Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(q_i) Tz(d_i).
    Body i is Craig frame i before its joint turns, so its pos is (a_{i-1}, -d_i sin alpha_{i-1},
    d_i cos alpha_{i-1}) and its quat Rx(alpha_{i-1}) in its parent, and every hinge is about the
    body's z axis (tests/test_scene.py checks the chain against the table to 1e-6 m).
    Joint position limits, from the same page (rad): q_min = [-2.8973, -1.7628, -2.8973,
    -3.0718, -2.8973, -0.0175, -2.8973], q_max = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973,
    3.7525, 2.8973]; its velocity, acceleration and jerk limits are the export's
    (ddhrl.stroker.arms.PANDA).
  * Dynamics: link masses, centres of mass and inertia tensors (about the centre of mass, in
    Craig frame i: the body frame here) from Gaz, Cognetti, Oliva, Robuffo Giordano, De Luca,
    "Dynamic Identification of the Franka Emika Panda Robot With Retrieval of Feasible
    Parameters Using Penalty-Based Optimization", IEEE RA-L 4(4), 2019 (link 1..7: 4.970684,
    0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522 kg). Link 1's centre-of-mass
    height (-0.04762 m), which joint torques cannot identify (its axis is vertical), is the
    value used with their set. The link 0 base is fixed and carries no inertial. The pen holder
    (0.15 kg, our estimate of an aluminium clamp of its size) and the pen case (0.015 kg, as the
    UR5e's) are a body welded to link 7: the holder a solid cylinder of 2 cm radius, 5 cm
    long, the case a thin tube, summed about their joint centre of mass.
  * Servos: position actuators with Franka's joint torque limits (87 N m joints 1-4, 12 N m
    joints 5-7), kp and kv giving a 20 Hz critically damped joint at the drawing poses'
    reflected inertia, as the UR5e's: kp = I w^2, kv = 2 I w, w = 2 pi 20 Hz, I the diagonal of
    the joint-space inertia at the nine initial poses (mean) with armature (below each
    actuator). Franka publishes no rotor inertias or gear ratios: the armature is our
    estimate, as the UR5e's rotor x gear ratio^2 with 100:1 drives (1e-5 kg m^2 -> 0.1 for
    the 87 N m joints, 3e-6 -> 0.03 for the 12 N m joints), plus light viscous joint damping
    for gear friction (1 and 0.2 N m s/rad, ours). ctrlrange = joint range. Franka's
    controller compensates gravity with its own model, so gravity is disabled (see the UR5e's
    header for why that and not gravcomp).
  * Tool: a pen holder in place of a gripper (the Panda's hand is not needed to hold a pen):
    an adapter disc on the flange (ISO 9409-1-31.5, 63 mm) and a clamp around the pen case,
    ending 0.05 m out (the site "holder_end", a safety point); the same pen case and spring
    pen as the UR5e's, the case from 0.03 to 0.12 m out, the pen sticking out of it by
    PEN_TRAVEL: the relaxed tip ddhrl.stroker.arms.PANDA.tip_offset = 0.135 m out.
  * Table and sheet: the UR5e scene's workbench and 21 x 21 cm sheet, centred 0.6 m in front
    of the base axis along +y (arms.PANDA.drawing_centre, which says why not nearer): joint 1
    turns by pi/2 to face it, and the arm reaches it with its elbow up, its wrist well above
    the table and every joint more than 0.5 rad from its limits at the initial poses.

  Speed (MJX): as the UR5e's, the pen-tip sphere against the surface plane is the only
  colliding pair (contype = conaffinity = 0 on every other geom), and the same Newton solver
  with ls_iterations=4, but iterations=4, not 2 (an 8-dof tree, one contact;
  tests/test_scene.py checks them converged in every drawing condition of
  ddhrl.stroker.conditions). Two iterations are not converged on a slippery sheet: a
  pyramidal cone's edges are nearly parallel at low friction, and with two the pen tip sinks
  millimetres into the sheet and the spring pen bounces off it past its travel, a protective
  stop the converged solve does not have; the UR5e's two are converged there too.
  Integrator: implicitfast at 2 ms, not the UR5e's explicit Euler. At the drawing poses joints
  1 and 3 turn nearly the same mass (their joint-space inertia cross term is 0.88 of the
  diagonal's geometric mean, the UR5e's largest 0.52), so one coupled mode has a small
  inertia, and its servo damping at these gains is too stiff for an explicit update: the
  explicit step's largest eigenvalue is 3.6 there (unstable; 0.88 for the UR5e), and strokes
  saturate joints 1 and 3. implicitfast integrates the damping implicitly; every stroke then
  settles in time (tests/test_scene.py).
-->
<mujoco model="panda_pen">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>

  <option timestep="0.002" integrator="implicitfast" solver="Newton" iterations="4" ls_iterations="4"
          cone="pyramidal">
    <flag gravity="disable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0" group="1" rgba="0.92 0.92 0.9 1"/>
    <default class="large">
      <joint armature="0.1" damping="1"/>
      <position forcerange="-87 87"/>
    </default>
    <default class="small">
      <joint armature="0.03" damping="0.2"/>
      <position forcerange="-12 12"/>
    </default>
    <default class="dark">
      <geom rgba="0.2 0.2 0.22 1"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.45 0.35"
             rgb2="0.5 0.4 0.3" width="256" height="256"/>
    <material name="wood" texture="grid" texrepeat="4 4"/>
  </asset>

  <worldbody>
    <light name="top" pos="0 0.5 1.5" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <camera name="overview" pos="0.9 1.2 0.8" xyaxes="-0.77 0.64 0 -0.3 -0.36 0.88"/>
    <camera name="paper" pos="0 0.6 0.9" xyaxes="1 0 0 0 1 0"/>

    <!-- The UR5e scene's drawing surface, workbench and sheet (see its comments), the sheet
         centred at arms.PANDA.drawing_centre. -->
    <geom name="surface" type="plane" size="0.5 0.5 0.01" rgba="0 0 0 0" conaffinity="1"/>
    <geom name="table_top" type="box" pos="0 0.3 -0.0202" size="0.5 0.5 0.02" material="wood"/>
    <geom name="paper" type="box" pos="0 0.6 -0.0001" size="0.105 0.105 0.0001"
          rgba="1 1 1 1"/>

    <body name="link0" pos="0 0 0">
      <geom name="base" type="cylinder" fromto="0 0 0 0 0 0.14" size="0.075" class="dark"/>
      <geom type="box" pos="-0.06 0 0.03" size="0.08 0.07 0.03" class="dark"/>

      <body name="link1" pos="0 0 0.333">
        <inertial mass="4.970684" pos="0.003875 0.002081 -0.04762"
                  fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
        <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973" class="large"/>
        <geom type="cylinder" fromto="0 0 -0.193 0 0 -0.06" size="0.06"/>
        <geom type="cylinder" fromto="0 -0.06 0 0 0.06 0" size="0.06"/>

        <body name="link2" quat="0.70710678 -0.70710678 0 0">
          <inertial mass="0.646926" pos="-0.003141 -0.02872 0.003495"
                    fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" axis="0 0 1" range="-1.7628 1.7628" class="large"/>
          <geom type="capsule" fromto="0 -0.06 0 0 -0.2 0" size="0.06"/>

          <body name="link3" pos="0 -0.316 0" quat="0.70710678 0.70710678 0 0">
            <inertial mass="3.228604" pos="0.027518 0.039252 -0.066502"
                      fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973" class="large"/>
            <geom type="cylinder" fromto="0 0 -0.12 0 0 -0.04" size="0.06"/>
            <geom type="capsule" fromto="0.02 0 -0.02 0.0825 0 0" size="0.055"/>

            <body name="link4" pos="0.0825 0 0" quat="0.70710678 0.70710678 0 0">
              <inertial mass="3.587895" pos="-0.05317 0.104419 0.027454"
                        fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" axis="0 0 1" range="-3.0718 -0.0698" class="large"/>
              <geom type="cylinder" fromto="0 0 -0.055 0 0 0.055" size="0.055"/>
              <geom type="capsule" fromto="-0.02 0.02 0 -0.0825 0.1 0" size="0.055"/>

              <body name="link5" pos="-0.0825 0.384 0" quat="0.70710678 -0.70710678 0 0">
                <inertial mass="1.225946" pos="-0.011953 0.041065 -0.038437"
                          fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973" class="small"/>
                <geom type="capsule" fromto="0 0 -0.26 0 0 -0.08" size="0.05"/>
                <geom type="capsule" fromto="0 0.06 -0.06 0 0.06 0" size="0.035"/>

                <body name="link6" quat="0.70710678 0.70710678 0 0">
                  <inertial mass="1.666555" pos="0.060149 -0.014117 -0.010517"
                            fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" axis="0 0 1" range="-0.0175 3.7525" class="small"/>
                  <geom type="cylinder" fromto="0 0 -0.05 0 0 0.03" size="0.05"/>
                  <geom type="capsule" fromto="0.02 0 0 0.088 0 0" size="0.045"/>

                  <body name="link7" pos="0.088 0 0" quat="0.70710678 0.70710678 0 0">
                    <inertial mass="0.735522" pos="0.010517 -0.004252 0.061597"
                              fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196
                                           -0.000741"/>
                    <joint name="joint7" axis="0 0 1" range="-2.8973 2.8973" class="small"/>
                    <geom type="cylinder" fromto="0 0 -0.04 0 0 0.09" size="0.045" class="dark"/>
                    <geom type="cylinder" fromto="0 0 0.09 0 0 0.107" size="0.0315"/>
                    <site name="flange" pos="0 0 0.107" size="0.005"/>
                    <!-- The holder's clamp ends 0.05 m out from the flange. -->
                    <site name="holder_end" pos="0 0 0.157" size="0.004"/>

                    <!-- Pen holder (0.15 kg) and pen case (0.015 kg), welded to the flange:
                         adapter disc 0-0.01 m and clamp 0.01-0.05 m out, the case 0.03-0.12 m. -->
                    <body name="pen_holder" pos="0 0 0.107">
                      <inertial mass="0.165" pos="0 0 0.02955" diaginertia="9.07e-5 9.07e-5 3.04e-5"/>
                      <geom type="cylinder" fromto="0 0 0 0 0 0.01" size="0.0315" class="dark"/>
                      <geom type="box" pos="0 0 0.03" size="0.02 0.02 0.02" class="dark"/>
                      <geom name="pen_case" type="cylinder" fromto="0 0 0.03 0 0 0.12"
                            size="0.0075" rgba="0.85 0.2 0.15 1"/>

                      <!-- The UR5e's spring pen (see its comments): at qpos 0 its tip sticks
                           out PEN_TRAVEL = 1.5 cm past the case, 0.135 m from the flange. -->
                      <body name="pen" pos="0 0 0.12">
                        <inertial mass="0.01" pos="0 0 -0.025" diaginertia="5e-6 5e-6 1e-7"/>
                        <joint name="pen_slide" type="slide" axis="0 0 -1" stiffness="200"
                               damping="1.5"/>
                        <geom type="capsule" fromto="0 0 -0.07 0 0 0.006" size="0.004"
                              rgba="0.9 0.9 0.9 1"/>
                        <geom type="cylinder" fromto="0 0 0 0 0 0.0145" size="0.0015"
                              rgba="0.1 0.1 0.1 1"/>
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
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- kp = I w^2, kv = 2 I w with w = 2 pi 20 Hz and I the joint's reflected inertia at the
         initial poses, mean of the nine (1.68, 1.94, 1.21, 0.915, 0.0623, 0.0683, 0.0349 kg m^2
         with armature; tests/test_scene.py recomputes them). ctrlrange = joint range. -->
    <position name="joint1" joint="joint1" class="large" kp="26500" kv="422"
              ctrlrange="-2.8973 2.8973"/>
    <position name="joint2" joint="joint2" class="large" kp="30700" kv="488"
              ctrlrange="-1.7628 1.7628"/>
    <position name="joint3" joint="joint3" class="large" kp="19000" kv="303"
              ctrlrange="-2.8973 2.8973"/>
    <position name="joint4" joint="joint4" class="large" kp="14400" kv="230"
              ctrlrange="-3.0718 -0.0698"/>
    <position name="joint5" joint="joint5" class="small" kp="984" kv="15.7"
              ctrlrange="-2.8973 2.8973"/>
    <position name="joint6" joint="joint6" class="small" kp="1080" kv="17.2"
              ctrlrange="-0.0175 3.7525"/>
    <position name="joint7" joint="joint7" class="small" kp="552" kv="8.8"
              ctrlrange="-2.8973 2.8973"/>
  </actuator>
</mujoco>
