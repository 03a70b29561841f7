<!-- FetchSlide for MJX: gymnasium-robotics' FetchSlide-v4 (assets/fetch/slide.xml, shared.xml,
     robot.xml) with the 7-DoF arm replaced by the gripper link on three world-aligned slide joints.
     Written for MJX (vdx envs/fetch); numbers that set the task are Fetch's:
     - gripper link, weld and finger boxes as in fetch_push.xml (Fetch's values);
     - table: body at (1.32441906 0.75018422 0.2), half size (0.625 0.45 0.2), friction
       0.1 0.005 0.0001; puck: cylinder radius 0.025, half height 0.02, mass 2, friction
       0.1 0.005 0.0001, free joint damping 0.01;
     - timestep 0.002 (20 substeps make the 0.04 s control step), Euler, pyramidal cone.
     Two departures, both because MJX (JAX implementation) has no cylinder-box collision:
     - the table top that the puck and the fingers touch is a plane at z = 0.4 (the table's top
       face); the box below it is drawn only. The plane has no edges: a puck struck past the
       table's far edge (x > 1.949, 0.24 m beyond the farthest goal) slides on at table height
       instead of falling to the floor; either way the episode is lost.
     - the fingers touch the puck through a massless sphere of the puck's radius at the puck's
       centre. Against the fingers' vertical faces and edges, which span the puck's mid height
       whenever the gripper is within 6 cm of the table, the sphere gives the same contact point
       and normal as the cylinder's side (both are the horizontal line to the axis).
     - the puck stands on the table through 8 small massless spheres on its bottom rim (and 4 on
       its top rim, for a tipped puck) instead of MJX's 3-point plane-cylinder contact: the
       reference's cylinder-box contact supports the puck at 4 rim points, and a 3-point base
       lets a struck puck rock onto one point and blow up (measured in C MuJoCo and MJX).
     No geom collides by contype/conaffinity: every contact is an explicit <pair> that carries the
     values MuJoCo would mix from its two geoms (a pair does not inherit them): condim and friction
     the larger, solref and solimp the mean, margin the larger.
     The task code (envs/fetch) sets solver iterations and substeps from its settings. -->
<mujoco model="vdx_fetch_slide">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" cone="pyramidal" solver="Newton"
          iterations="4" ls_iterations="8">
    <flag warmstart="enable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0"/>
    <default class="visual">
      <geom group="1" density="0"/>
    </default>
    <default class="contact">
      <geom type="sphere" size="0.002" density="0" group="3" rgba="0 0 0 0"/>
    </default>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.44 0.85 0.56" rgb2="0.46 0.87 0.58" width="32" height="32"/>
    <material name="floor_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.2 0.2 0.2 1"/>
    <material name="table_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.93 0.93 0.93 1"/>
    <material name="puck_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.2 0.2 0.2 1"/>
    <material name="gripper_mat" shininess="0.03" specular="0.4" reflectance="0" rgba="0.356 0.361 0.376 1"/>
  </asset>

  <worldbody>
    <light directional="true" ambient="0.2 0.2 0.2" diffuse="0.8 0.8 0.8" specular="0.3 0.3 0.3"
           castshadow="false" pos="0 0 4" dir="0 0 -1" name="light0"/>
    <geom class="visual" name="floor0" pos="1 0.75 0" size="1.05 0.7 1" type="plane" material="floor_mat"/>
    <site name="target0" pos="1.4 0.75 0.42" size="0.02 0.02 0.02" rgba="1 0 0 1" type="sphere"/>

    <body name="table0" pos="1.32441906 0.75018422 0.2">
      <geom class="visual" name="table0_box" size="0.625 0.45 0.1995" type="box" material="table_mat"/>
      <geom name="table0" pos="0 0 0.2" size="0.625 0.45 0.05" type="plane" material="table_mat"/>
    </body>

    <!-- mocap target; the task moves it each step (gripper position + 0.05 * action, clamped). -->
    <body name="robot0:mocap" mocap="true" pos="1.013 0.74915 0.4355" quat="0.70710678 0 0.70710678 0">
      <geom class="visual" type="box" size="0.005 0.005 0.005" rgba="0 0.5 0 0.7"/>
    </body>

    <!-- Gripper link at the grip site start (1.013 0.74915 0.4155) + 0.02 along the link's x,
         which points down in this orientation. Slide axes are given in the link frame:
         local z = world x, local y = world y, local -x = world z. -->
    <body name="robot0:gripper_link" pos="1.013 0.74915 0.4355" quat="0.70710678 0 0.70710678 0">
      <joint name="robot0:slide_x" type="slide" axis="0 0 1"/>
      <joint name="robot0:slide_y" type="slide" axis="0 1 0"/>
      <joint name="robot0:slide_z" type="slide" axis="-1 0 0"/>
      <inertial diaginertia="0.0024 0.0019 0.0013" mass="1.5175" pos="-0.09 -0.0001 -0.0017" quat="0 0.7071 0 0.7071"/>
      <geom class="visual" name="robot0:palm" type="box" pos="-0.06 0 0" size="0.045 0.03 0.025" material="gripper_mat"/>
      <geom name="robot0:r_gripper_finger_link" type="box" pos="0 0.0079 0" size="0.0385 0.007 0.0135" material="gripper_mat"/>
      <geom name="robot0:l_gripper_finger_link" type="box" pos="0 -0.0079 0" size="0.0385 0.007 0.0135" material="gripper_mat"/>
      <site name="robot0:grip" pos="0.02 0 0" rgba="0 0 0 0" size="0.02 0.02 0.02"/>
    </body>

    <body name="object0" pos="1.7 1.1 0.42">
      <joint name="object0:joint" type="free" damping="0.01"/>
      <geom name="object0" size="0.025 0.02" type="cylinder" mass="2" material="puck_mat"/>
      <!-- table contact: rim spheres (radius 2 mm, centres 2 mm inside the rim) -->
      <geom name="object0_rim0" class="contact" pos="0.02125 0.00880 -0.018"/>
      <geom name="object0_rim1" class="contact" pos="0.00880 0.02125 -0.018"/>
      <geom name="object0_rim2" class="contact" pos="-0.00880 0.02125 -0.018"/>
      <geom name="object0_rim3" class="contact" pos="-0.02125 0.00880 -0.018"/>
      <geom name="object0_rim4" class="contact" pos="-0.02125 -0.00880 -0.018"/>
      <geom name="object0_rim5" class="contact" pos="-0.00880 -0.02125 -0.018"/>
      <geom name="object0_rim6" class="contact" pos="0.00880 -0.02125 -0.018"/>
      <geom name="object0_rim7" class="contact" pos="0.02125 -0.00880 -0.018"/>
      <geom name="object0_top0" class="contact" pos="0.02300 0.00000 0.018"/>
      <geom name="object0_top1" class="contact" pos="0.00000 0.02300 0.018"/>
      <geom name="object0_top2" class="contact" pos="-0.02300 0.00000 0.018"/>
      <geom name="object0_top3" class="contact" pos="-0.00000 -0.02300 0.018"/>
      <!-- finger contact -->
      <geom name="object0_side" class="contact" size="0.025"/>
      <site name="object0" pos="0 0 0" size="0.02 0.02 0.02" rgba="1 0 0 1" type="sphere"/>
    </body>
  </worldbody>

  <equality>
    <weld body1="robot0:mocap" body2="robot0:gripper_link" relpose="0 0 0 1 0 0 0"
          solref="0.02 1" solimp="0.9 0.95 0.001"/>
  </equality>

  <contact>
    <!-- finger (condim 4, friction 1 0.05 0.01, solref 0.01 1, solimp 0.99 0.99 0.01, margin 0.001)
         with the table (condim 3, friction 0.1 0.005 0.0001, solref 0.02 1, solimp 0.9 0.95 0.001) -->
    <pair name="r_finger_table" geom1="table0" geom2="robot0:r_gripper_finger_link" condim="4"
          friction="1 1 0.05 0.01 0.01" solref="0.015 1" solimp="0.945 0.97 0.0055 0.5 2" margin="0.001"/>
    <pair name="l_finger_table" geom1="table0" geom2="robot0:l_gripper_finger_link" condim="4"
          friction="1 1 0.05 0.01 0.01" solref="0.015 1" solimp="0.945 0.97 0.0055 0.5 2" margin="0.001"/>
    <!-- finger with the puck (condim 3, friction 0.1 0.005 0.0001, default solref and solimp) -->
    <pair name="r_finger_object" geom1="object0_side" geom2="robot0:r_gripper_finger_link" condim="4"
          friction="1 1 0.05 0.01 0.01" solref="0.015 1" solimp="0.945 0.97 0.0055 0.5 2" margin="0.001"/>
    <pair name="l_finger_object" geom1="object0_side" geom2="robot0:l_gripper_finger_link" condim="4"
          friction="1 1 0.05 0.01 0.01" solref="0.015 1" solimp="0.945 0.97 0.0055 0.5 2" margin="0.001"/>
    <!-- puck (its rim spheres) with the table: both friction 0.1 0.005 0.0001, default solref and
         solimp -->
    <pair name="rim0_table" geom1="table0" geom2="object0_rim0" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
    <pair name="rim1_table" geom1="table0" geom2="object0_rim1" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
    <pair name="rim2_table" geom1="table0" geom2="object0_rim2" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
    <pair name="rim3_table" geom1="table0" geom2="object0_rim3" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
    <pair name="rim4_table" geom1="table0" geom2="object0_rim4" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
    <pair name="rim5_table" geom1="table0" geom2="object0_rim5" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
    <pair name="rim6_table" geom1="table0" geom2="object0_rim6" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
    <pair name="rim7_table" geom1="table0" geom2="object0_rim7" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
    <pair name="top0_table" geom1="table0" geom2="object0_top0" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
    <pair name="top1_table" geom1="table0" geom2="object0_top1" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
    <pair name="top2_table" geom1="table0" geom2="object0_top2" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
    <pair name="top3_table" geom1="table0" geom2="object0_top3" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"
          solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2" margin="0"/>
  </contact>
</mujoco>
