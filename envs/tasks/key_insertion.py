"""Key insertion (xArm-like): the gripper holds a key that must go into a lock's keyhole.

The precision task of the arm's three.  The same gantry as peg-in-cup (x carriage,
y saddle, z column, a parallel-jaw gripper) holds a flat key rigidly from the start.  The
lock is a mocap block placed per episode within a few millimetres on the table; its top
face has a slot 10.4 x 2.1 mm (the visible keyhole is a dark inlay; the face around it is
a ring of hidden boxes, the slot's floor another).  The key's tip collides as two small
spheres at its corners, 6.9 mm apart along x (0.5 mm across): it goes in when it is within
1.75 mm of the slot's centre along x and 1.05 mm along y (`TOLERANCE`: a sphere over
the slot's edge slides in off it), and a key that misses lands on the face and stays
there.  A capsule tip slid in from further off (its contact sank into the face under the
full servo), and MuJoCo C and MJX disagreed on its contacts.

Action: delta end-effector xyz in [-1, 1]^3, 3 mm per unit per step (the authors' key
step), added to the position targets of the three slide servos.  15 steps per episode.
Guided offsets 0.3 x and y (the authors' key mask): the lock's placement range is
6 x 6 mm and the slot is longer along x, so x needs the smaller correction.
Success (final step): the tip's centre more than 5 mm below the face (a key resting on
the face has its centre about 0.2 mm above it) and within the slot's outline.
The camera looks down at 70 degrees from 12 cm with a 16 degree field: 2.5 pixels per
millimetre at 84 x 84, so the keyhole is about 26 x 5 pixels and the tolerance 4 pixels
along x, 2.5 along y.  Framed for the slot: looking down at 60 degrees, a key resting in
front of the slot looked much like one in it, and the OT reward ranked them worse
(docs/key-insertion.md).
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from envs.tasks.gantry import GantryTask, tip_position

STEP_SIZE = 0.003  # metres per unit action per step
FACE_HEIGHT = 0.03  # the lock's top face
HOME_TIP = np.array([0.0, 0.0, FACE_HEIGHT + 0.015])  # key tip at qpos = 0
SLOT_HALF = np.array([0.0052, 0.00105])  # the keyhole's half-extent (x, y)
TIP_RADIUS = 0.00025
TIP_HALF_LENGTH = 0.00345  # the tip spheres' distance from the key's axis along x
# How far the key's axis may be off the slot's centre and still go in: a tip sphere whose
# centre is over the slot slides in off the edge.  1.75 mm along x, 1.05 mm along y.
TOLERANCE = SLOT_HALF - np.array([TIP_HALF_LENGTH, 0.0])
SLOT_FLOOR = FACE_HEIGHT - 0.012
SUCCESS_DEPTH = 0.005  # the tip's centre this far below the face
APPROACH_HEIGHT = FACE_HEIGHT + 0.004  # tip height while aligning over the slot
INSERT_HEIGHT = FACE_HEIGHT - 0.009
REGION = 0.003
# The column's servo pushes with at most this force (N): a key pressed onto the face by
# the full servo (kp 5000 over a centimetre's error) sinks half a millimetre into the
# soft contact and slips sideways into the slot.
Z_FORCE = 6.0

_CARRIAGE_Z = 0.2
_GRIPPER_BELOW_CARRIAGE = 0.11
TIP_BELOW_GRIPPER = _CARRIAGE_Z - _GRIPPER_BELOW_CARRIAGE - HOME_TIP[2]
_JOINT_RANGE = np.array([[-0.012, 0.012], [-0.012, 0.012], [-0.03, 0.01]])


def _face_xml() -> str:
    """The face around the slot (four boxes) and the slot's floor, all hidden colliders."""
    hx, hy = SLOT_HALF
    wall_hz = (FACE_HEIGHT - SLOT_FLOOR) / 2
    zc = FACE_HEIGHT - wall_hz
    side, end = 0.006, 0.006
    boxes = [
        ("face_left", (-(hx + side), 0.0, zc), (side, hy + end, wall_hz)),
        ("face_right", (hx + side, 0.0, zc), (side, hy + end, wall_hz)),
        ("face_front", (0.0, -(hy + end), zc), (hx, end, wall_hz)),
        ("face_back", (0.0, hy + end, zc), (hx, end, wall_hz)),
        ("slot_floor", (0.0, 0.0, SLOT_FLOOR - 0.002), (hx, hy, 0.002)),
    ]
    return "\n        ".join(
        f'<geom name="{n}" type="box" size="{s[0]:.5f} {s[1]:.5f} {s[2]:.5f}" '
        f'pos="{p[0]:.5f} {p[1]:.5f} {p[2]:.5f}" group="3" rgba="0 0 0 1"/>' for n, p, s in boxes)


COLLIDERS = ("face_left", "face_right", "face_front", "face_back", "slot_floor")

XML = f"""
<mujoco model="key_insertion">
  <compiler angle="degree"/>
  <option timestep="0.004" gravity="0 0 0" integrator="Euler"/>
  <default>
    <geom contype="0" conaffinity="0" friction="0.5 0.005 0.0001"/>
    <joint type="slide" damping="100" limited="true"/>
    <position kp="5000" ctrllimited="true"/>
  </default>
  <worldbody>
    <light name="sun" pos="0.3 -0.4 1.2" dir="-0.25 0.33 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <geom name="table" type="plane" size="0.3 0.3 0.02" rgba="0.55 0.45 0.35 1"/>
    <camera name="front" pos="0 -0.041 0.1478" xyaxes="1 0 0 0 0.940 0.342" fovy="16"/>
    <body name="lock" mocap="true" pos="0 0 0">
        <geom name="lock_body" type="box" size="0.014 0.01 {FACE_HEIGHT / 2 - 0.0005:.5f}"
              pos="0 0 {FACE_HEIGHT / 2 - 0.0005:.5f}" rgba="0.2 0.35 0.6 1"/>
        <geom name="lock_face" type="box" size="0.014 0.01 0.0005" pos="0 0 {FACE_HEIGHT - 0.0005:.5f}"
              rgba="0.85 0.85 0.88 1"/>
        <geom name="keyhole" type="box" size="{SLOT_HALF[0]} {SLOT_HALF[1]} 0.0003"
              pos="0 0 {FACE_HEIGHT + 0.0001:.5f}" rgba="0.04 0.04 0.06 1"/>
        {_face_xml()}
    </body>
    <body name="carriage" pos="0 0 {_CARRIAGE_Z}">
      <joint name="x" axis="1 0 0" range="{_JOINT_RANGE[0, 0]} {_JOINT_RANGE[0, 1]}"/>
      <geom name="beam" type="box" size="0.2 0.012 0.01" rgba="0.85 0.85 0.85 1" mass="0.2"/>
      <body name="saddle" pos="0 0 0">
        <joint name="y" axis="0 1 0" range="{_JOINT_RANGE[1, 0]} {_JOINT_RANGE[1, 1]}"/>
        <geom name="saddle" type="box" size="0.02 0.02 0.015" rgba="0.9 0.55 0.1 1" mass="0.1"/>
        <body name="gripper" pos="0 0 -{_GRIPPER_BELOW_CARRIAGE}">
          <joint name="z" axis="0 0 1" range="{_JOINT_RANGE[2, 0]} {_JOINT_RANGE[2, 1]}" damping="30"/>
          <geom name="column" type="capsule" size="0.006 0.05" pos="0 0 0.055" rgba="0.85 0.85 0.85 1" mass="0.1"/>
          <geom name="palm" type="box" size="0.013 0.006 0.004" pos="0 0 0" rgba="0.25 0.25 0.25 1" mass="0.1"/>
          <geom name="finger_l" type="box" size="0.002 0.004 0.007" pos="-0.0075 0 -0.011" rgba="0.2 0.2 0.2 1" mass="0.02"/>
          <geom name="finger_r" type="box" size="0.002 0.004 0.007" pos="0.0075 0 -0.011" rgba="0.2 0.2 0.2 1" mass="0.02"/>
          <geom name="key_bow" type="box" size="0.0055 0.0012 0.006" pos="0 0 -0.011" rgba="0.9 0.75 0.2 1" mass="0.01"/>
          <geom name="key_blade" type="box" size="{TIP_HALF_LENGTH + TIP_RADIUS:.5f} 0.0006 {(TIP_BELOW_GRIPPER - 0.017) / 2:.5f}"
                pos="0 0 -{(TIP_BELOW_GRIPPER + 0.017) / 2:.5f}" rgba="0.95 0.8 0.25 1" mass="0.01"/>
          <geom name="tip_left" type="sphere" size="{TIP_RADIUS}" pos="-{TIP_HALF_LENGTH} 0 -{TIP_BELOW_GRIPPER:.5f}"
                group="3" contype="1" conaffinity="1" mass="0.002"/>
          <geom name="tip_right" type="sphere" size="{TIP_RADIUS}" pos="{TIP_HALF_LENGTH} 0 -{TIP_BELOW_GRIPPER:.5f}"
                group="3" contype="1" conaffinity="1" mass="0.002"/>
          <site name="tip" pos="0 0 -{TIP_BELOW_GRIPPER:.5f}" group="4"/>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    {chr(10).join(f'<pair geom1="{t}" geom2="{g}" solref="0.008 1"/>' for t in ("tip_left", "tip_right") for g in COLLIDERS)}
  </contact>
  <actuator>
    <position name="ax" joint="x" ctrlrange="{_JOINT_RANGE[0, 0]} {_JOINT_RANGE[0, 1]}"/>
    <position name="ay" joint="y" ctrlrange="{_JOINT_RANGE[1, 0]} {_JOINT_RANGE[1, 1]}"/>
    <position name="az" joint="z" ctrlrange="{_JOINT_RANGE[2, 0]} {_JOINT_RANGE[2, 1]}"
              forcelimited="true" forcerange="-{Z_FORCE} {Z_FORCE}"/>
  </actuator>
</mujoco>
"""

DEMO_PLACEMENTS = np.array([[0.0, 0.0]])
# The validation placements keep 1.05 mm from the evaluation ring, so most lie within
# 2 mm of the region's centre, where the replay often goes in by itself (their offsets from
# the demo's, in tolerances: median 1.3); the validation sweep records its demo at the
# region's edge instead, from which they lie a median 2.1 tolerances off (the evaluation
# placements from the demo's: 2.1 to 2.7).
VALIDATION_DEMO_PLACEMENTS = np.array([[0.0, REGION]])
# Ten fixed evaluation placements over the 6 x 6 mm region, each at least twice the
# tolerance from the demo's (|offset / TOLERANCE| >= 2), so the replayed demo misses them:
# the band |y| < 2 mm near x = 0 is the replay's own.
EVAL_PLACEMENTS = np.array([
    [0.0, 0.00284], [0.0, -0.00284], [0.00289, 0.00137], [-0.00289, 0.00137],
    [0.00289, -0.00137], [-0.00289, -0.00137], [0.00158, 0.00231], [-0.00158, 0.00252],
    [0.00175, -0.00242], [-0.00175, -0.00231],
])


def _tip_offset(data, placement):
    """The tip's (x, y) offset from the slot's centre and its height."""
    tip = tip_position(data)
    return tip[:2] - placement, tip[2]


@dataclasses.dataclass(frozen=True)
class KeyInsertion(GantryTask):
    name: str = "key_insertion"
    xml: str = XML
    camera: str = "front"
    action_size: int = 3
    episode_length: int = 15
    substeps: int = 10
    guide_mask: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.3, 1.0, 0.0]))
    placement_low: np.ndarray = dataclasses.field(default_factory=lambda: np.array([-REGION, -REGION]))
    placement_high: np.ndarray = dataclasses.field(default_factory=lambda: np.array([REGION, REGION]))
    demo_placements: np.ndarray = dataclasses.field(default_factory=lambda: DEMO_PLACEMENTS.copy())
    eval_placements: np.ndarray = dataclasses.field(default_factory=lambda: EVAL_PLACEMENTS.copy())
    validation_demo_placements: np.ndarray = dataclasses.field(
        default_factory=lambda: VALIDATION_DEMO_PLACEMENTS.copy(), repr=False)
    base_policy: str = "vinn"
    # peg-in-cup's 2 cm cannot fit in a 6 mm region: the tighter tolerance, 1.05 mm, as
    # peg-in-cup's 2 cm is about its cup's inner radius
    validation_distance: float = float(TOLERANCE.min())
    step_size: float = STEP_SIZE

    def success(self, mjx_model, data, placement):
        dxy, z = _tip_offset(data, placement)
        inside = jnp.all(jnp.abs(dxy) < jnp.asarray(SLOT_HALF))
        return (z < FACE_HEIGHT - SUCCESS_DEPTH) & inside

    def expert_action(self, mjx_model, data, placement, t):
        """Align over the slot at approach height over the first 8 steps, then insert."""
        tip, target_tip = tip_position(data), data.ctrl + jnp.asarray(HOME_TIP)
        t = t.astype(jnp.float32)
        # Plan on the servo targets (the commanded tip), correct with the measured tip.
        xy_err = jnp.asarray(placement) - 0.5 * (tip[:2] + target_tip[:2])
        xy = xy_err / jnp.maximum(8.0 - t, 1.0)
        aligned = jnp.all(jnp.abs(tip[:2] - placement) < 0.0004)
        z_goal = jnp.where((t >= 8) & aligned, INSERT_HEIGHT, APPROACH_HEIGHT)
        z_span = jnp.where(t >= 8, jnp.maximum(13.0 - t, 1.0), jnp.maximum(5.0 - t, 1.0))
        z = (z_goal - target_tip[2]) / z_span
        return jnp.clip(jnp.concatenate([xy, z[None]]) / self.step_size, -1.0, 1.0)

    def dense_reward(self, mjx_model, data, placement):
        """Minus the tip's path length to the insertion point (privileged), as peg-in-cup's:
        the horizontal distance to the slot's centre plus the height above the insertion
        depth, plus, below the face outside the slot, twice the depth below the face (the
        climb back out).  Horizontal error in units of the tolerance along each axis times
        the tighter tolerance, so a miss along x costs what an equally near miss along y does."""
        dxy, z = _tip_offset(data, placement)
        tolerance = jnp.asarray(TOLERANCE)
        lateral = jnp.linalg.norm(dxy / tolerance) * float(TOLERANCE.min())
        outside_below = jnp.any(jnp.abs(dxy) >= tolerance) & (z < FACE_HEIGHT)
        climb = jnp.where(outside_below, FACE_HEIGHT - z, 0.0)
        return -(lateral + jnp.abs(z - INSERT_HEIGHT) + 2.0 * climb)

    def state_features(self, mjx_model, data, placement):
        """Tip xyz (from home), lock xy and the tip's horizontal offset from the slot, in
        millimetres: the placements span +-3."""
        tip = tip_position(data)
        return 1000.0 * jnp.concatenate([tip - jnp.asarray(HOME_TIP), placement, tip[:2] - placement])
