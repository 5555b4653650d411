"""Small MJCF scenes used only by the tests."""

ALL_GEOMS_XML = """
<mujoco model="all_geoms">
  <option gravity="0 0 0"/>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="1 1 0.1" rgba="0.6 0.6 0.6 1"/>
    <geom name="box" type="box" pos="0.25 0 0.1" size="0.08 0.05 0.1" euler="0 0 30" rgba="0.9 0.2 0.2 1"/>
    <geom name="sphere" type="sphere" pos="-0.25 0.1 0.1" size="0.09" rgba="0.2 0.9 0.2 1"/>
    <geom name="capsule" type="capsule" pos="0 0.3 0.08" size="0.05 0.12" euler="0 90 20" rgba="0.2 0.2 0.9 1"/>
    <geom name="ellipsoid" type="ellipsoid" pos="0 -0.3 0.1" size="0.12 0.06 0.08" euler="10 0 45" rgba="0.9 0.9 0.2 1"/>
    <geom name="cylinder" type="cylinder" pos="0.05 0.02 0.06" size="0.06 0.06" euler="30 0 0" rgba="0.9 0.2 0.9 1"/>
    <geom name="hidden" type="sphere" pos="0 0 0.5" size="0.1" group="3" rgba="1 1 1 1"/>
    <body name="rig" pos="0 -0.9 0.7">
      <joint name="rig_x" type="slide" axis="1 0 0"/>
      <joint name="rig_yaw" type="hinge" axis="0 0 1"/>
      <geom type="sphere" size="0.01" group="4"/>
      <camera name="eye" pos="0 0 0" xyaxes="1 0 0 0 0.6 0.8" fovy="60"/>
    </body>
  </worldbody>
</mujoco>
"""
