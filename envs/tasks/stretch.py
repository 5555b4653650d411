"""The Stretch-like mobile manipulator that the Stretch tasks share: a base that drives
along the floor (x), a lift on its mast (z), an arm that extends from the lift (y) and a
gripper at the arm's end, all position servos on slides; the camera rides in the gripper.

The gripper keeps its orientation, so its frame's axes are the world's and a gripper-frame
Δtranslation is a delta on the three slides' targets (`DeltaTargetTask`).  The two fingers
point along +y; each ends in a short hook pointing inwards, so closed fingers behind a bar
catch it by contact alone (the drawer's and the door's handles).  With `gripper=True` a
fourth servo opens and closes them (one finger slide, the other mirrored by an equality);
without, they stay closed and the action is the 3-D translation (the light switch).

What varies per episode is the robot's start pose: a placement is an offset of some of
the three slides (`StretchTask.placement_joints`) from their home, applied to the joints
and to their servos' targets; the world stays put.  The egocentric camera (`gripper_cam`)
sits above and behind the fingers, looking forward and 35 degrees down with the fingers
at the bottom of the image, so every action moves the whole view.

Physics: Euler without implicit damping (the Env's default), no gravity (the servos hold
the robot; the tasks have no free bodies); masses and armatures keep the slides' servos
(kp 5000; damping 300 on the base, which carries the rest, 100 on the others) stable at
the 4 ms step.  The world's bodies come after the robot's, so the robot's joints are the
first in qpos and the tip the first site.  Collisions are the explicit pairs that a
task declares: the fingertips against its handle or switch, nothing else.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from envs.core import DeltaTargetTask

STEP_SIZE = 0.025  # metres per unit action per step (peg-in-cup's, the residual's reach of 0.2 x 2.5 cm a step)
# The slides in action order (x, y, z) and each one's index in qpos (the tree's order is
# base, lift, arm).
JOINTS = ("base_x", "arm", "lift")
QPOS_INDEX = (0, 2, 1)
JOINT_RANGE = np.array([[-0.15, 0.15], [-0.08, 0.22], [-0.15, 0.15]])
LIFT_HOME = 0.6  # the lift carriage's height at qpos = 0
ARM_LENGTH = 0.25
FINGER_LENGTH = 0.07
FINGER_RADIUS = 0.006
HOOK_LENGTH = 0.012  # each finger's inward hook, at its tip
FINGER_OPEN = 0.035  # a finger's x from the gripper's axis, open
FINGER_CLOSED = 0.014  # ... closed: the hooks' ends 2 mm apart
GRIP_TRAVEL = FINGER_OPEN - FINGER_CLOSED  # each finger's, closed (0) to open
GRIPPER_Y = 0.04 + ARM_LENGTH + 0.015  # the palm's front face from the base at arm = 0
# The fingertip site (between the hook ends) at qpos = 0: x, y, z in the world.
HOME_TIP = np.array([0.0, GRIPPER_Y + FINGER_LENGTH, LIFT_HOME - 0.03])


def _finger_xml(side: str, sign: int, travel: float) -> str:
    """One finger (sign -1 left, +1 right): a capsule along +y from the palm and an inward
    hook at its end; it slides outwards by up to `travel` (0: fixed, closed)."""
    lo, hi = (-travel, 0.0) if sign < 0 else (0.0, travel)
    y = FINGER_LENGTH - FINGER_RADIUS
    joint = (f'<joint name="finger_{side}" axis="1 0 0" range="{lo:.4f} {hi:.4f}" damping="5" armature="0.05"/>'
             if travel else "")
    return f"""
            <body name="finger_{side}" pos="{sign * FINGER_CLOSED:.4f} 0 0">
              {joint}
              <geom name="finger_{side}" type="capsule" fromto="0 0 0 0 {y:.4f} 0" size="{FINGER_RADIUS}"
                    rgba="0.15 0.15 0.17 1" mass="0.02"/>
              <geom name="hook_{side}" type="capsule" fromto="0 {y:.4f} 0 {-sign * HOOK_LENGTH:.4f} {y:.4f} 0"
                    size="{FINGER_RADIUS}" rgba="0.15 0.15 0.17 1" mass="0.005"/>
            </body>"""


def scene_xml(name: str, world: str, *, pairs: str = "", gripper: bool = False) -> str:
    """The robot in a room with `world` (MJCF inside <worldbody>) and `pairs` (<pair>s).

    Actuators in action order: x (base), y (arm), z (lift), then with `gripper` the grip
    (0 closed to `FINGER_OPEN - FINGER_CLOSED` open, each finger)."""
    travel = GRIP_TRAVEL if gripper else 0.0
    fingers = _finger_xml("left", -1, travel) + _finger_xml("right", 1, travel)
    grip_actuator = (f'<position name="grip" joint="finger_right" kp="500" ctrlrange="0 {travel:.4f}"/>'
                     if gripper else "")
    equality = ('<equality><joint joint1="finger_left" joint2="finger_right" polycoef="0 -1 0 0 0"/></equality>'
                if gripper else "")
    lo, hi = JOINT_RANGE[:, 0], JOINT_RANGE[:, 1]
    return f"""
<mujoco model="{name}">
  <compiler angle="degree"/>
  <option timestep="0.004" gravity="0 0 0" integrator="Euler"/>
  <default>
    <geom contype="0" conaffinity="0" friction="0.5 0.005 0.0001"/>
    <joint type="slide" limited="true"/>
    <position ctrllimited="true"/>
  </default>
  <worldbody>
    <light name="sun" pos="0.4 -0.6 1.8" dir="-0.2 0.3 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" size="2 2 0.02" rgba="0.45 0.47 0.5 1"/>
    <body name="base" pos="0 0 0.1">
      <joint name="base_x" axis="1 0 0" range="{lo[0]} {hi[0]}" damping="300" armature="0.2"/>
      <geom name="base" type="box" size="0.12 0.12 0.1" rgba="0.12 0.12 0.14 1" mass="2"/>
      <geom name="mast" type="box" size="0.02 0.02 0.45" pos="-0.08 0 0.45" rgba="0.2 0.2 0.22 1" mass="0.2"/>
      <body name="lift" pos="-0.08 0 {LIFT_HOME - 0.1}">
        <joint name="lift" axis="0 0 1" range="{lo[2]} {hi[2]}" damping="100" armature="0.2"/>
        <geom name="carriage" type="box" size="0.035 0.035 0.03" rgba="0.9 0.9 0.9 1" mass="0.3"/>
        <body name="arm" pos="0.08 0.04 0">
          <joint name="arm" axis="0 1 0" range="{lo[1]} {hi[1]}" damping="100" armature="0.2"/>
          <geom name="arm" type="box" size="0.018 {ARM_LENGTH / 2} 0.012" pos="0 {ARM_LENGTH / 2} 0"
                rgba="0.25 0.25 0.27 1" mass="0.3"/>
          <body name="gripper" pos="0 {ARM_LENGTH + 0.015} -0.03">
            <geom name="wrist" type="box" size="0.012 0.012 0.018" pos="0 -0.012 0.018" rgba="0.25 0.25 0.27 1" mass="0.05"/>
            <geom name="palm" type="box" size="0.03 0.012 0.012" pos="0 -0.004 0" rgba="0.8 0.45 0.1 1" mass="0.1"/>
            <camera name="gripper_cam" pos="0 -0.05 0.1" xyaxes="1 0 0 0 0.574 0.819" fovy="80"/>
            <site name="tip" pos="0 {FINGER_LENGTH} 0" group="4"/>
            {fingers}
          </body>
        </body>
      </body>
    </body>
    {world}
  </worldbody>
  <contact>
    {pairs}
  </contact>
  {equality}
  <actuator>
    <position name="a_base" joint="base_x" kp="5000" ctrlrange="{lo[0]} {hi[0]}"/>
    <position name="a_arm" joint="arm" kp="5000" ctrlrange="{lo[1]} {hi[1]}" forcelimited="true" forcerange="-40 40"/>
    <position name="a_lift" joint="lift" kp="5000" ctrlrange="{lo[2]} {hi[2]}"/>
    {grip_actuator}
  </actuator>
</mujoco>
"""


HOOKED = ("finger_left", "finger_right", "hook_left", "hook_right")  # the geoms that meet a handle bar


def bar_handle_xml(x: float, standoff: float, half_length: float, radius: float) -> str:
    """A vertical bar handle on two posts, for inside a door's or a drawer's body: the bar's
    axis at lateral `x` and `standoff` in front (-y) of the body's origin, its posts
    `half_length` above and below the origin (the bar's round ends reach `radius` further)."""
    post = (f'type="box" size="0.005 {standoff / 2:.4f} 0.005" rgba="0.2 0.2 0.22 1" mass="0.01"')
    return f"""
      <geom name="post_top" {post} pos="{x} {-standoff / 2:.4f} {half_length - 0.005}"/>
      <geom name="post_bottom" {post} pos="{x} {-standoff / 2:.4f} {-half_length + 0.005}"/>
      <geom name="bar" type="capsule" fromto="{x} {-standoff:.4f} {-half_length} {x} {-standoff:.4f} {half_length}"
            size="{radius}" rgba="0.2 0.2 0.22 1" mass="0.02"/>"""


def bar_handle_pairs(front: str) -> str:
    """The fingers and hooks against the bar, the hooks against the `front` it stands on."""
    return "\n    ".join([f'<pair geom1="{g}" geom2="bar"/>' for g in HOOKED]
                          + [f'<pair geom1="{h}" geom2="{front}"/>' for h in ("hook_left", "hook_right")])


def hook_and_pull(data, t, approach, reach, pull, pull_span, approach_end, reach_end, close_end):
    """The scripted hook-and-pull on the servo targets (the commanded tip and grip), in
    [-1, 1]^4: open and go to the tip goal `approach` by step `approach_end`, reach
    `reach` (the hooks past the bar) by `reach_end`, close until `close_end`, then head for
    `pull`, `pull_span` steps away."""
    cmd = jnp.asarray(HOME_TIP) + data.ctrl[:3]
    t = t.astype(jnp.float32)
    goal = jnp.where(t < approach_end, approach, jnp.where(t < close_end, reach, pull))
    span = jnp.where(t < approach_end, approach_end - t,
                     jnp.where(t < reach_end, reach_end - t, jnp.where(t < close_end, 1.0, pull_span)))
    move = (goal - cmd) / jnp.maximum(span, 1.0) / STEP_SIZE
    grip = (jnp.where(t < reach_end, GRIP_TRAVEL, 0.0) - data.ctrl[3]) / GRIP_TRAVEL
    return jnp.clip(jnp.concatenate([move, grip[None]]), -1.0, 1.0)


def tip_position(data) -> jnp.ndarray:
    """The fingertip site (between the hooks' ends) in the world."""
    return data.site_xpos[0]


def reach_then_progress(data, goal, progress):
    """The Stretch tasks' dense reward: minus the tip's distance to `goal` while nothing has
    moved, blended into the task's `progress` (clipped to [0, 1]; 1 is worth 10 cm of the
    tip's path)."""
    progress = jnp.clip(progress, 0.0, 1.0)
    distance = jnp.linalg.norm(tip_position(data) - goal)
    return -(1.0 - progress) * distance + 0.1 * progress


class StretchTask(DeltaTargetTask):
    """The robot's start pose from a placement: the slides `placement_axes` (of x, y, z)
    start offset by the placement, their servos' targets too.  A subclass declares
    `step_size` and `placement_axes` among its fields."""

    def apply_placement(self, mj_model, mjx_model, data, placement):
        axes = np.asarray(self.placement_axes)
        qpos = data.qpos.at[np.asarray(QPOS_INDEX)[axes]].set(placement)
        return data.replace(qpos=qpos, ctrl=data.ctrl.at[axes].set(placement))

    def start_tip(self, placement):
        """The fingertip's world position at the start pose `placement`."""
        return jnp.asarray(HOME_TIP, jnp.float32).at[np.asarray(self.placement_axes)].add(placement)

    def set_placement_c(self, d, placement):
        """The start pose on a MuJoCo C `MjData` (the calibration tests' replay)."""
        axes = np.asarray(self.placement_axes)
        d.qpos[np.asarray(QPOS_INDEX)[axes]] = placement
        d.ctrl[axes] = placement
