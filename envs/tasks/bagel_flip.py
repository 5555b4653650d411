"""Bagel flip (xArm-like): a spatula on the arm slides under a bagel on a pan and turns it over.

The gantry of peg-in-cup (x carriage, y saddle, z column) ends in a wrist that pitches a
spatula: a thin blade (6 x 7 cm) pointing along +x.  The bagel is a free body: a ring of
eight hidden collision spheres (its body), four small feet under it that rest on the pan,
and visual geoms whose two faces differ (a dark crust on top, a pale one below), so a flip
shows in pixels.  The feet hold the body 4 mm above the pan, so the blade slides under it
without pushing it along; the body touches the blade only when the blade rises.

How it flips: the blade sweeps along +x at pan level and rises as a ramp once its tip is
under the bagel's near half.  The lifted near side turns the bagel about its far feet,
past upright, and it falls onto its top face.  The lift's start decides the outcome: too
early (a bagel further along than the demo's) and the blade rises before it reaches the
body; too late (a bagel nearer) and the blade is under its centre, carries it flat and
throws it off.  Both are fixed by moving the ramp along z alone, the guided subspace of
the authors' code; the sweep along x is the same for every placement.

Action: delta [x, y, z, pitch] in [-1, 1]^4, 5 cm (and 0.25 rad) per unit per step, added
to the four servos' targets.  25 steps.  Guided offsets: z.  Semi-guided: x, y and z.
Success (final step): the bagel upside down (its up axis within 25 degrees of straight
down), resting on the pan (centre below 2.5 cm) and within 12.5 cm of the pan's centre.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from envs.tasks.gantry import GantryTask, tip_position

STEP_SIZE = np.array([0.05, 0.05, 0.05, 0.25])  # metres (radians for the pitch) per unit action per step
RING = 0.022  # the body spheres' centres, from the bagel's axis
BODY_RADIUS = 0.009
CRUST_RADIUS = 0.0125  # the visual tube's radius
RADIUS = RING + CRUST_RADIUS  # the bagel's outer radius, as seen
REST_HEIGHT = 0.013  # the bagel's centre above the pan, on its feet
FOOT_RADIUS = 0.003
N_BODY, N_FEET = 8, 4
PAN_CENTRE = np.array([0.035, 0.0])
IN_PAN = 0.125  # how far the bagel's centre may be from the pan's centre
FLIPPED_UP_Z = -0.9  # the up axis's z below this: upside down
RESTING_HEIGHT = 0.025
BLADE_HALF = (0.03, 0.035, 0.0008)  # along x, y, z
BLADE_FRICTION = 0.5  # bagel on blade; bagel on pan 1.0
HOME_TIP = np.array([-0.13, 0.0, 0.0012])  # the blade's tip at qpos = 0 (its centre 1.2 mm above the pan)
# The expert's sweep and ramp: the tip moves SWEEP metres along +x per step; the blade rises
# with slope RAMP_SLOPE from where its tip is RAMP_DEPTH past the bagel's near edge, to RAMP_TOP.
SWEEP = 0.0106
RAMP_DEPTH = 0.005
RAMP_SLOPE = 0.8
RAMP_TOP = 0.06
REGION = np.array([0.075, 0.01])  # the bagel's centre, +- this in x and y
# How far the lift's start may be off the bagel and still flip it (the demo's replay flips
# bagels within about 1.5 cm of the demo's along x): the eval placements keep twice this.
TOLERANCE = 0.015

_CARRIAGE_Z = 0.5  # above the camera, out of its view
_HANDLE_TOP = 0.15  # where the handle meets the column, above the blade
_JOINT_RANGE = np.array([[-0.01, 0.27], [-0.03, 0.03], [-0.001, 0.1], [-0.3, 1.0]])


def _bagel_xml() -> str:
    g = []
    for i in range(N_BODY):
        a = 2 * np.pi * i / N_BODY
        g.append(f'<geom name="body{i}" type="sphere" size="{BODY_RADIUS}" pos="{RING * np.cos(a):.5f} '
                 f'{RING * np.sin(a):.5f} 0" group="3" mass="0.006"/>')
    for i in range(N_FEET):
        a = 2 * np.pi * (i + 0.5) / N_FEET
        g.append(f'<geom name="foot{i}" type="sphere" size="{FOOT_RADIUS}" pos="{RING * np.cos(a):.5f} '
                 f'{RING * np.sin(a):.5f} {FOOT_RADIUS - REST_HEIGHT:.5f}" group="3" mass="0.001"/>')
    for i in range(N_BODY):
        a, b = 2 * np.pi * i / N_BODY, 2 * np.pi * (i + 1) / N_BODY
        p, q = RING * np.array([np.cos(a), np.sin(a)]), RING * np.array([np.cos(b), np.sin(b)])
        g.append(f'<geom name="crust{i}" type="capsule" size="{CRUST_RADIUS}" fromto="{p[0]:.5f} {p[1]:.5f} 0 '
                 f'{q[0]:.5f} {q[1]:.5f} 0" rgba="0.72 0.45 0.2 1" mass="0"/>')
    face_r, hole_r, face_z = RING + 0.8 * CRUST_RADIUS, RING - 0.8 * CRUST_RADIUS, CRUST_RADIUS + 0.0003
    for name, z, rgba in (("top", face_z, "0.42 0.2 0.05 1"), ("bottom", -face_z, "0.96 0.9 0.72 1")):
        g.append(f'<geom name="{name}" type="cylinder" size="{face_r:.5f} 0.0008" pos="0 0 {z:.5f}" rgba="{rgba}" mass="0"/>')
        g.append(f'<geom name="{name}_hole" type="cylinder" size="{hole_r:.5f} 0.0009" pos="0 0 {z:.5f}" '
                 f'rgba="0.18 0.18 0.2 1" mass="0"/>')
    return "\n      ".join(g)


def _pairs_xml() -> str:
    pairs = [f'<pair geom1="body{i}" geom2="pan_surface"/>' for i in range(N_BODY)]
    pairs += [f'<pair geom1="foot{i}" geom2="pan_surface"/>' for i in range(N_FEET)]
    f = BLADE_FRICTION
    pairs += [f'<pair geom1="body{i}" geom2="blade" friction="{f} {f} 0.005 0.0001 0.0001"/>' for i in range(N_BODY)]
    return "\n    ".join(pairs)


_WRIST_X = HOME_TIP[0] - 2 * BLADE_HALF[0]  # the wrist, from the column (at x = 0 at qpos = 0)
XML = f"""
<mujoco model="bagel_flip">
  <compiler angle="radian"/>
  <option timestep="0.004" integrator="implicitfast"/>
  <default>
    <geom contype="0" conaffinity="0" friction="1.0 0.005 0.0001"/>
    <joint type="slide" damping="100" limited="true"/>
    <position kp="5000" ctrllimited="true"/>
  </default>
  <worldbody>
    <light name="sun" pos="0.3 -0.4 1.2" dir="-0.25 0.33 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <geom name="pan_surface" type="plane" size="0.4 0.4 0.02" rgba="0.55 0.45 0.35 1"/>
    <geom name="pan_rim" type="cylinder" size="0.168 0.002" pos="{PAN_CENTRE[0]} {PAN_CENTRE[1]} 0.0005" rgba="0.15 0.15 0.17 1"/>
    <geom name="pan" type="cylinder" size="0.16 0.002" pos="{PAN_CENTRE[0]} {PAN_CENTRE[1]} 0.0008" rgba="0.32 0.32 0.35 1"/>
    <camera name="front" pos="0.01 -0.24 0.36" xyaxes="1 0 0 0 0.832 0.555" fovy="36"/>
    <body name="carriage" pos="0.25 0 {_CARRIAGE_Z}" gravcomp="1">
      <joint name="x" axis="1 0 0" range="{_JOINT_RANGE[0, 0]} {_JOINT_RANGE[0, 1]}"/>
      <geom name="beam" type="box" size="0.02 0.3 0.015" pos="-0.25 0 0.02" rgba="0.85 0.85 0.85 1" mass="0.2"/>
      <body name="saddle" pos="-0.25 0 0" gravcomp="1">
        <joint name="y" axis="0 1 0" range="{_JOINT_RANGE[1, 0]} {_JOINT_RANGE[1, 1]}"/>
        <geom name="saddle" type="box" size="0.03 0.03 0.025" rgba="0.9 0.55 0.1 1" mass="0.1"/>
        <body name="column" pos="0 0 0" gravcomp="1">
          <joint name="z" axis="0 0 1" range="{_JOINT_RANGE[2, 0]} {_JOINT_RANGE[2, 1]}"/>
          <geom name="column" type="capsule" size="0.01 {(_CARRIAGE_Z - _HANDLE_TOP) / 2:.4f}" pos="0 0 -{(_CARRIAGE_Z - _HANDLE_TOP) / 2:.4f}"
                rgba="0.85 0.85 0.85 1" mass="0.1"/>
          <body name="wrist" pos="{_WRIST_X:.4f} 0 -{_CARRIAGE_Z - HOME_TIP[2]:.4f}" gravcomp="1">
            <joint name="pitch" type="hinge" axis="0 -1 0" range="{_JOINT_RANGE[3, 0]} {_JOINT_RANGE[3, 1]}"
                   damping="2" armature="0.001"/>
            <site name="tip" pos="{2 * BLADE_HALF[0]} 0 0" group="4"/>
            <geom name="handle" type="capsule" fromto="{-_WRIST_X:.4f} 0 {_HANDLE_TOP:.4f} -0.015 0 0.03"
                  size="0.006" rgba="0.25 0.25 0.25 1" mass="0.05"/>
            <geom name="neck" type="capsule" fromto="-0.015 0 0.03 0 0 0.002" size="0.004" rgba="0.25 0.25 0.25 1" mass="0.01"/>
            <geom name="blade" type="box" size="{BLADE_HALF[0]} {BLADE_HALF[1]} {BLADE_HALF[2]}" pos="{BLADE_HALF[0]} 0 0"
                  rgba="0.8 0.82 0.85 1" mass="0.05"/>
          </body>
        </body>
      </body>
    </body>
    <body name="bagel" pos="0 0 {REST_HEIGHT}">
      <freejoint name="bagel"/>
      {_bagel_xml()}
    </body>
  </worldbody>
  <contact>
    {_pairs_xml()}
  </contact>
  <actuator>
    <position name="ax" joint="x" ctrlrange="{_JOINT_RANGE[0, 0]} {_JOINT_RANGE[0, 1]}"/>
    <position name="ay" joint="y" ctrlrange="{_JOINT_RANGE[1, 0]} {_JOINT_RANGE[1, 1]}"/>
    <position name="az" joint="z" ctrlrange="{_JOINT_RANGE[2, 0]} {_JOINT_RANGE[2, 1]}"/>
    <position name="apitch" joint="pitch" ctrlrange="{_JOINT_RANGE[3, 0]} {_JOINT_RANGE[3, 1]}" kp="50"/>
  </actuator>
</mujoco>
"""

_BAGEL_QPOS = 4  # the bagel's free joint follows the four servo joints
DEMO_PLACEMENTS = np.array([[-0.04, 0.0], [0.04, 0.0]])
# Every placement 2 cm from the evaluation set lies within 1.3 cm of a demo's, where the
# replay flips the bagel itself; the validation sweep records its demos at the region's
# ends instead, 2.5 to 4.5 cm from its placements (x in [-5, -3] and [3, 5] cm).
VALIDATION_DEMO_PLACEMENTS = np.array([[-0.075, 0.0], [0.075, 0.0]])
# Ten fixed evaluation placements: the region's two ends and its middle, each at least twice
# the tolerance (3 cm) along x from both demos' (the bands around them are the replay's own).
EVAL_PLACEMENTS = np.array([
    [-0.075, -0.008], [-0.075, 0.008], [-0.07, 0.0],
    [-0.01, -0.005], [-0.005, 0.008], [0.005, -0.008], [0.01, 0.005],
    [0.07, 0.0], [0.075, -0.008], [0.075, 0.008],
])


def bagel_pose(data):
    """The bagel's centre [3] and its up axis (the body's z axis) [3] in the world."""
    return data.xpos[-1], data.xmat[-1][:, 2]


def tool_targets(placement, t):
    """The expert's servo targets [4] after step t for a bagel at `placement`: the sweep
    along x (the same for every placement), y on the bagel's, the ramp in z, pitch 0."""
    x = HOME_TIP[0] + SWEEP * (t + 1.0)
    start = placement[0] - RADIUS + RAMP_DEPTH
    lift = jnp.clip(RAMP_SLOPE * (x - start), 0.0, RAMP_TOP)
    return jnp.stack([x - HOME_TIP[0], placement[1], lift, jnp.zeros_like(lift)])


@dataclasses.dataclass(frozen=True)
class BagelFlip(GantryTask):
    name: str = "bagel_flip"
    xml: str = XML
    camera: str = "front"
    action_size: int = 4
    episode_length: int = 25
    substeps: int = 10
    guide_mask: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, 1.0, 0.0]))
    semi_guide_mask: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 1.0, 1.0, 0.0]))
    placement_low: np.ndarray = dataclasses.field(default_factory=lambda: -REGION.copy())
    placement_high: np.ndarray = dataclasses.field(default_factory=lambda: REGION.copy())
    demo_placements: np.ndarray = dataclasses.field(default_factory=lambda: DEMO_PLACEMENTS.copy())
    eval_placements: np.ndarray = dataclasses.field(default_factory=lambda: EVAL_PLACEMENTS.copy())
    validation_demo_placements: np.ndarray = dataclasses.field(
        default_factory=lambda: VALIDATION_DEMO_PLACEMENTS.copy(), repr=False)
    base_policy: str = "vinn"
    step_size: np.ndarray = dataclasses.field(default_factory=lambda: STEP_SIZE.copy())

    def apply_placement(self, mj_model, mjx_model, data, placement):
        return data.replace(qpos=data.qpos.at[_BAGEL_QPOS:_BAGEL_QPOS + 2].set(placement))

    def success(self, mjx_model, data, placement):
        centre, up = bagel_pose(data)
        in_pan = jnp.linalg.norm(centre[:2] - jnp.asarray(PAN_CENTRE)) < IN_PAN
        return (up[2] < FLIPPED_UP_Z) & in_pan & (centre[2] < RESTING_HEIGHT)

    def expert_action(self, mjx_model, data, placement, t):
        """Steer the servo targets onto `tool_targets` for this step."""
        goal = tool_targets(jnp.asarray(placement), t.astype(jnp.float32))
        return jnp.clip((goal - data.ctrl) / jnp.asarray(self.step_size), -1.0, 1.0)

    def dense_reward(self, mjx_model, data, placement):
        """How far the bagel is from upside down, (1 + up_z) / 2 in [0, 1], plus the
        centre's distance outside the pan in units of 5 cm, negated (privileged)."""
        centre, up = bagel_pose(data)
        outside = jnp.maximum(jnp.linalg.norm(centre[:2] - jnp.asarray(PAN_CENTRE)) - IN_PAN, 0.0)
        return -(0.5 * (1.0 + up[2]) + outside / 0.05)

    def object_position(self, mjx_model, data, placement):
        """The bagel's centre xy: it moves as it is lifted and flipped."""
        return bagel_pose(data)[0][:2]

    def state_features(self, mjx_model, data, placement):
        """The tip's xyz (from home) and the wrist's pitch, the bagel's centre and up axis,
        and its placement; lengths in decimetres."""
        centre, up = bagel_pose(data)
        tip = tip_position(data) - jnp.asarray(HOME_TIP)
        return jnp.concatenate([10.0 * tip, data.qpos[3:4], 10.0 * centre, up, 10.0 * jnp.asarray(placement)])
