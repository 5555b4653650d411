"""Peg in a cup (xArm-like): a Cartesian gripper holding a peg must insert it in a cup.

The robot is a visible gantry arm (x carriage, y saddle, z column) ending in a
parallel-jaw gripper that holds a peg rigidly from the start.  The cup is a mocap body
placed per episode in a square on the table; its wall is a ring of hidden capsules (the
visible cup is a cylinder), so a misaligned peg lands on the rim and stays above it.

Action: delta end-effector xyz in [-1, 1]^3, 4 cm per unit per step, added to the
position targets of the three slide-joint servos (so an offset accumulates over the
episode, which is what gives FISH's residual its reach).  20 steps per episode.
Success (final step): the peg's tip below the rim and within the cup's inner radius.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from envs.tasks.gantry import GantryTask, tip_position

STEP_SIZE = 0.04  # metres per unit action per step
HOME_TIP = np.array([0.0, 0.0, 0.17])  # peg tip at qpos = 0
TIP_BELOW_GRIPPER = 0.11
RIM_HEIGHT = 0.071
RING_RADIUS = 0.022  # wall capsule centres
WALL_RADIUS = 0.004
INNER_RADIUS = RING_RADIUS - WALL_RADIUS
PEG_RADIUS = 0.008
APPROACH_HEIGHT = 0.105  # tip height while moving over the cup
INSERT_HEIGHT = 0.02
N_WALL = 10
REGION = 0.08

_JOINT_RANGE = np.array([[-0.16, 0.16], [-0.16, 0.16], [-0.16, 0.05]])


def _walls_xml() -> str:
    walls = []
    for i in range(N_WALL):
        a = 2 * np.pi * i / N_WALL
        walls.append(f'<geom name="wall{i}" type="capsule" size="{WALL_RADIUS} 0.031" '
                     f'pos="{RING_RADIUS * np.cos(a):.5f} {RING_RADIUS * np.sin(a):.5f} 0.035" group="3" '
                     f'rgba="0 0 0 1"/>')
    return "\n        ".join(walls)


def _pairs_xml() -> str:
    pairs = ['<pair geom1="peg" geom2="table"/>']
    pairs += [f'<pair geom1="peg" geom2="wall{i}"/>' for i in range(N_WALL)]
    return "\n    ".join(pairs)


XML = f"""
<mujoco model="peg_in_cup">
  <compiler angle="degree"/>
  <option timestep="0.004" gravity="0 0 0" integrator="Euler"/>
  <default>
    <geom contype="0" conaffinity="0" friction="0.5 0.005 0.0001"/>
    <joint type="slide" damping="100" limited="true"/>
    <position kp="5000" ctrllimited="true"/>
  </default>
  <worldbody>
    <light name="sun" pos="0.3 -0.4 1.2" dir="-0.25 0.33 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <geom name="table" type="plane" size="0.45 0.45 0.02" rgba="0.55 0.45 0.35 1"/>
    <geom name="rail_left" type="box" size="0.02 0.4 0.02" pos="-0.32 0 0.4" rgba="0.3 0.3 0.35 1"/>
    <geom name="rail_right" type="box" size="0.02 0.4 0.02" pos="0.32 0 0.4" rgba="0.3 0.3 0.35 1"/>
    <camera name="front" pos="0 -0.40 0.50" xyaxes="1 0 0 0 0.72 0.69" fovy="34"/>
    <body name="cup" mocap="true" pos="0 0 0">
        <geom name="cup_body" type="cylinder" size="0.027 0.035" pos="0 0 0.035" rgba="0.15 0.45 0.85 1"/>
        <geom name="cup_rim" type="cylinder" size="0.029 0.002" pos="0 0 0.07" rgba="0.95 0.95 0.95 1"/>
        <geom name="cup_opening" type="cylinder" size="0.018 0.001" pos="0 0 0.0725" rgba="0.05 0.1 0.25 1"/>
        {_walls_xml()}
    </body>
    <body name="carriage" pos="0 0 0.4">
      <joint name="x" axis="1 0 0" range="{_JOINT_RANGE[0, 0]} {_JOINT_RANGE[0, 1]}"/>
      <geom name="beam" type="box" size="0.34 0.025 0.02" rgba="0.85 0.85 0.85 1" mass="0.2"/>
      <body name="saddle" pos="0 0 0">
        <joint name="y" axis="0 1 0" range="{_JOINT_RANGE[1, 0]} {_JOINT_RANGE[1, 1]}"/>
        <geom name="saddle" type="box" size="0.04 0.04 0.03" rgba="0.9 0.55 0.1 1" mass="0.1"/>
        <body name="gripper" pos="0 0 -0.12">
          <joint name="z" axis="0 0 1" range="{_JOINT_RANGE[2, 0]} {_JOINT_RANGE[2, 1]}"/>
          <geom name="column" type="capsule" size="0.015 0.1" pos="0 0 0.1" rgba="0.85 0.85 0.85 1" mass="0.1"/>
          <geom name="palm" type="box" size="0.035 0.02 0.012" pos="0 0 -0.01" rgba="0.25 0.25 0.25 1" mass="0.1"/>
          <geom name="finger_l" type="box" size="0.006 0.012 0.03" pos="-0.018 0 -0.045" rgba="0.2 0.2 0.2 1" mass="0.02"/>
          <geom name="finger_r" type="box" size="0.006 0.012 0.03" pos="0.018 0 -0.045" rgba="0.2 0.2 0.2 1" mass="0.02"/>
          <geom name="peg" type="capsule" size="{PEG_RADIUS} 0.042" pos="0 0 -0.06" rgba="0.9 0.15 0.15 1"
                contype="1" conaffinity="1" mass="0.05"/>
          <site name="tip" pos="0 0 -{TIP_BELOW_GRIPPER}"/>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    {_pairs_xml()}
  </contact>
  <actuator>
    <position name="ax" joint="x" ctrlrange="{_JOINT_RANGE[0, 0]} {_JOINT_RANGE[0, 1]}"/>
    <position name="ay" joint="y" ctrlrange="{_JOINT_RANGE[1, 0]} {_JOINT_RANGE[1, 1]}"/>
    <position name="az" joint="z" ctrlrange="{_JOINT_RANGE[2, 0]} {_JOINT_RANGE[2, 1]}"/>
  </actuator>
</mujoco>
"""

# A second camera for `envs.make("peg_in_cup", views=("front", "side"))`: looking along
# -x, 17 degrees down, so the cup's and the tip's y run across its image.
SIDE_CAMERA = '<camera name="side" pos="0.70 0 0.30" xyaxes="0 1 0 -0.30 0 0.954" fovy="28"/>'

DEMO_PLACEMENTS = np.array([[-0.045, -0.04], [0.045, -0.035], [0.0, 0.05]])
# Ten fixed evaluation placements spread over the region (a jittered 4x3 grid minus
# two cells), none within 2 cm of a demo placement.
EVAL_PLACEMENTS = np.array([
    [-0.065, -0.07], [-0.01, -0.065], [0.065, -0.075],
    [-0.07, 0.005], [-0.02, 0.01], [0.03, 0.0], [0.075, 0.02],
    [-0.06, 0.07], [0.035, 0.075], [0.07, 0.065],
])


@dataclasses.dataclass(frozen=True)
class PegInCup(GantryTask):
    name: str = "peg_in_cup"
    xml: str = XML
    camera: str = "front"
    action_size: int = 3
    episode_length: int = 20
    substeps: int = 10
    guide_mask: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 1.0, 0.0]))
    placement_low: np.ndarray = dataclasses.field(default_factory=lambda: np.array([-REGION, -REGION]))
    placement_high: np.ndarray = dataclasses.field(default_factory=lambda: np.array([REGION, REGION]))
    demo_placements: np.ndarray = dataclasses.field(default_factory=lambda: DEMO_PLACEMENTS.copy())
    eval_placements: np.ndarray = dataclasses.field(default_factory=lambda: EVAL_PLACEMENTS.copy())
    base_policy: str = "vinn"
    extra_cameras: tuple = (("side", SIDE_CAMERA),)
    step_size: float = STEP_SIZE

    def success(self, mjx_model, data, placement):
        tip = tip_position(data)
        radial = jnp.linalg.norm(tip[:2] - placement)
        return (tip[2] < RIM_HEIGHT) & (radial < INNER_RADIUS)

    def expert_action(self, mjx_model, data, placement, t):
        """Glide to above the cup over the first 12 steps, then lower the peg in."""
        tip, target_tip = tip_position(data), data.ctrl + jnp.asarray(HOME_TIP)
        t = t.astype(jnp.float32)
        # Plan on the servo targets (the commanded tip), correct with the measured tip.
        xy_err = jnp.asarray(placement) - 0.5 * (tip[:2] + target_tip[:2])
        glide = jnp.maximum(12.0 - t, 1.0)
        xy = jnp.where(t < 12, xy_err / glide, xy_err)
        aligned = jnp.linalg.norm(tip[:2] - placement) < 0.006
        z_goal = jnp.where((t >= 12) & aligned, INSERT_HEIGHT, APPROACH_HEIGHT)
        z_span = jnp.where(t >= 12, jnp.maximum(17.0 - t, 1.0), jnp.maximum(6.0 - t, 1.0))
        z = (z_goal - target_tip[2]) / z_span
        return jnp.clip(jnp.concatenate([xy, z[None]]) / self.step_size, -1.0, 1.0)

    def dense_reward(self, mjx_model, data, placement):
        """Minus the length of the tip's shortest path to the insertion point (privileged):
        the horizontal distance to the cup's axis plus the height above the insertion depth,
        plus, when the tip is below the rim outside the cup, twice its depth below the rim
        (the climb back over the rim, and the same distance down again).
        Split rather than Euclidean so that a horizontal error costs the same at approach
        height as at the rim (with one 3-d norm, a 2 cm miss 8.5 cm above the goal costs
        2 mm).  The over-the-rim term (docs/dense-reward.md) makes a peg lowered beside the cup cost
        what it takes to undo; without it that was a local optimum of the oracle reward,
        2-3 cm from the axis and worth only that."""
        tip = tip_position(data)
        radial = jnp.linalg.norm(tip[:2] - placement)
        outside_below_rim = (radial >= INNER_RADIUS) & (tip[2] < RIM_HEIGHT)
        climb = jnp.where(outside_below_rim, RIM_HEIGHT - tip[2], 0.0)
        return -(radial + jnp.abs(tip[2] - INSERT_HEIGHT) + 2.0 * climb)

    def state_features(self, mjx_model, data, placement):
        """Tip xyz, cup xy and the tip's horizontal offset from the cup, in decimetres."""
        tip = tip_position(data)
        return 10.0 * jnp.concatenate([tip, placement, tip[:2] - placement])


@dataclasses.dataclass(frozen=True)
class PegInCupOneDemo(PegInCup):
    """Peg in a cup from one demonstration, at the region's centre: the test bed for FISH
    from a single demo (seven of the paper's nine tasks have one).  The same scene, region
    and evaluation placements as peg_in_cup (the nearest 2.2 cm from the demo's)."""
    name: str = "peg_in_cup_one_demo"
    demo_placements: np.ndarray = dataclasses.field(default_factory=lambda: np.array([[0.0, 0.0]]))
