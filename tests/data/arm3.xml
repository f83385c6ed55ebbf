<!-- arm3.urdf as MuJoCo 3 compiles it (mj_saveLastXML: the fixed tool link merged into link3,
     the fixed mount a <frame>), for the MJCF reader and the MuJoCo comparison. -->
<mujoco model="arm3">
  <compiler angle="radian"/>

  <worldbody>
    <frame pos="0.1 -0.05 0.02" quat="0.988771 0 0 0.149438">
      <body name="link1" pos="0.02 0.01 0.3" quat="0.995004 0 0 0.0998334">
        <inertial pos="0.013 -0.021 0.11" quat="0.953072 0.154858 -0.00056401 0.260139" mass="2.1" diaginertia="0.0315457 0.0272161 0.0182382"/>
        <joint name="shoulder_yaw" range="-3 3" actuatorfrcrange="-100 100"/>
        <body name="link2" pos="0.05 0.02 0.12" quat="0.977122 0.200621 0.0390048 -0.0588386">
          <inertial pos="0.19 0.017 -0.012" quat="-0.0750181 0.765943 -0.0415807 0.637161" mass="1.7" diaginertia="0.0435192 0.0405156 0.00596518"/>
          <joint name="shoulder_pitch" range="-3 3" actuatorfrcrange="-100 100" axis="0 1 0"/>
          <body name="link3" pos="0.41 0.03 -0.02" quat="0.995004 0 -0.0998334 0">
            <inertial pos="0.212898 -0.000430456 0.0199163" quat="0.0277302 0.748974 -0.122364 0.650613" mass="1.25" diaginertia="0.030648 0.0264523 0.0057674"/>
            <joint name="elbow" axis="0.0995037 0.597022 0.79603"/>
            <frame pos="0.33 0.015 0.01" quat="0.993761 0.0997087 0.00498959 0.0497295"/>
          </body>
        </body>
      </body>
    </frame>
  </worldbody>
</mujoco>
