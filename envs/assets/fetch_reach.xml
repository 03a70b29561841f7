<!-- FetchReach for MJX: gymnasium-robotics' FetchReach-v4 (assets/fetch/reach.xml, shared.xml,
     robot.xml) with the 7-DoF arm replaced by the gripper link on three world-aligned slide joints.
     Written for MJX (vdx envs/fetch); numbers that set the task are Fetch's:
     - gripper link: Fetch's inertial (mass 1.5175), fixed at the mocap orientation (1 0 1 0),
       welded to the mocap body with Fetch's weld (solref 0.02 1, solimp 0.9 0.95 0.001);
     - fingers: Fetch's finger boxes (size 0.0385 0.007 0.0135, centre 0.0079 off the axis),
       fixed closed (FetchPush blocks the gripper), Fetch's contact class (condim 4,
       friction 1 0.05 0.01, solref 0.01 1, solimp 0.99 0.99 0.01, margin 0.001);
     - table: body at (1.3 0.75 0.2), half size (0.25 0.35 0.2); no object; floor plane at (0.8 0.75 0);
     - timestep 0.002 (20 substeps make the 0.04 s control step), Euler, pyramidal cone.
     No geom collides by contype/conaffinity: every contact is an explicit <pair> that carries the
     values MuJoCo would mix from its two geoms (a pair does not inherit them): condim and friction
     the larger, solref and solimp the mean, margin the larger.
     The task code (envs/fetch) sets solver iterations and substeps from its settings. -->
<mujoco model="vdx_fetch_reach">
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
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.44 0.85 0.56" rgb2="0.46 0.87 0.58" width="32" height="32"/>
    <material name="floor_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.2 0.2 0.2 1"/>
    <material name="table_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.93 0.93 0.93 1"/>
    <material name="gripper_mat" shininess="0.03" specular="0.4" reflectance="0" rgba="0.356 0.361 0.376 1"/>
  </asset>

  <worldbody>
    <light directional="true" ambient="0.2 0.2 0.2" diffuse="0.8 0.8 0.8" specular="0.3 0.3 0.3"
           castshadow="false" pos="0 0 4" dir="0 0 -1" name="light0"/>
    <geom name="floor0" pos="0.8 0.75 0" size="0.85 0.70 1" type="plane" material="floor_mat"/>
    <site name="target0" pos="1.3 0.75 0.5" size="0.02 0.02 0.02" rgba="1 0 0 1" type="sphere"/>

    <body name="table0" pos="1.3 0.75 0.2">
      <geom name="table0" size="0.25 0.35 0.2" type="box" material="table_mat"/>
    </body>

    <!-- mocap target; the task moves it each step (gripper position + 0.05 * action, clamped). -->
    <body name="robot0:mocap" mocap="true" pos="1.3418 0.7491 0.5547" quat="0.70710678 0 0.70710678 0">
      <geom class="visual" type="box" size="0.005 0.005 0.005" rgba="0 0.5 0 0.7"/>
    </body>

    <!-- Gripper link at the grip site start (1.3418 0.7491 0.5347) + 0.02 along the link's x,
         which points down in this orientation. Slide axes are given in the link frame:
         local z = world x, local y = world y, local -x = world z. -->
    <body name="robot0:gripper_link" pos="1.3418 0.7491 0.5547" quat="0.70710678 0 0.70710678 0">
      <joint name="robot0:slide_x" type="slide" axis="0 0 1"/>
      <joint name="robot0:slide_y" type="slide" axis="0 1 0"/>
      <joint name="robot0:slide_z" type="slide" axis="-1 0 0"/>
      <inertial diaginertia="0.0024 0.0019 0.0013" mass="1.5175" pos="-0.09 -0.0001 -0.0017" quat="0 0.7071 0 0.7071"/>
      <geom class="visual" name="robot0:palm" type="box" pos="-0.06 0 0" size="0.045 0.03 0.025" material="gripper_mat"/>
      <geom name="robot0:r_gripper_finger_link" type="box" pos="0 0.0079 0" size="0.0385 0.007 0.0135" material="gripper_mat"/>
      <geom name="robot0:l_gripper_finger_link" type="box" pos="0 -0.0079 0" size="0.0385 0.007 0.0135" material="gripper_mat"/>
      <site name="robot0:grip" pos="0.02 0 0" rgba="0 0 0 0" size="0.02 0.02 0.02"/>
    </body>
  </worldbody>

  <equality>
    <weld body1="robot0:mocap" body2="robot0:gripper_link" relpose="0 0 0 1 0 0 0"
          solref="0.02 1" solimp="0.9 0.95 0.001"/>
  </equality>

  <contact>
    <!-- finger (condim 4, friction 1 0.05 0.01, solref 0.01 1, solimp 0.99 0.99 0.01, margin 0.001)
         with default geoms (condim 3, friction 1 0.005 0.0001, solref 0.02 1, solimp 0.9 0.95 0.001) -->
    <pair name="r_finger_table" geom1="robot0:r_gripper_finger_link" geom2="table0" condim="4"
          friction="1 1 0.05 0.01 0.01" solref="0.015 1" solimp="0.945 0.97 0.0055 0.5 2" margin="0.001"/>
    <pair name="l_finger_table" geom1="robot0:l_gripper_finger_link" geom2="table0" condim="4"
          friction="1 1 0.05 0.01 0.01" solref="0.015 1" solimp="0.945 0.97 0.0055 0.5 2" margin="0.001"/>
  </contact>
</mujoco>
