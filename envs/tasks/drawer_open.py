"""Drawer opening (Stretch-like): the gripper hooks a drawer's handle and pulls it open.

A cabinet against the far wall with one drawer on a slide (along -y, towards the robot;
its joint is the opening in metres).  The handle is a vertical bar on the drawer's front,
standing off it by `STANDOFF`.  The expert opens the gripper, lines up in front of the bar,
extends until the hooks are past it, closes them behind it and backs off: the bar rides
in the closed hooks (contact alone, no friction needed).  The robot's colliders are its
fingers and hooks, against the bar and the drawer's front.

What varies: the robot's start pose, lateral (base x, +-4 cm) and lift (z, +-5 cm).  The
replayed hooks catch the bar (2 cm between its posts, 3.4 cm with its round ends) within
1.5 cm laterally (the open hooks' gap, widened a little by the base servo's give when a
hook grazes the bar) and 2 cm in lift (`TOLERANCE`); further off they close beside, above
or below it.  A forward offset would not do: started
nearer, the replay presses the hooks against the drawer's front and still catches the bar.

Action: Δ(x, y, z) of the gripper, 2.5 cm per unit per step, and the grip (a delta on the
fingers' target, the whole travel per unit): the authors' 4-D Stretch action.  23 steps:
open and approach (8), reach past the bar (4), close (2), pull (9).  Guided offsets x and z
(the start pose's axes); semi-guided x, y, z; unguided all four.  Success (final step): the
drawer open by more than `SUCCESS_OPENING`.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from envs.tasks import stretch
from envs.tasks.stretch import StretchTask, tip_position

FRONT_Y = 0.5  # the closed drawer's front face
HANDLE = np.array([0.03, FRONT_Y - 0.035, stretch.HOME_TIP[2]])  # the bar's axis (x, y) and centre height
STANDOFF = FRONT_Y - HANDLE[1]
BAR_RADIUS = 0.007
BAR_HALF_LENGTH = 0.01
MAX_OPENING = 0.2
SUCCESS_OPENING = 0.08
TOLERANCE = np.array([0.015, 0.02])  # lateral and lift: how far off the replayed hooks still catch the bar
REGION = np.array([0.04, 0.05])
APPROACH_END, REACH_END, CLOSE_END, EPISODE = 8, 12, 14, 23
APPROACH_Y = HANDLE[1] - 0.045  # the tip's y in front of the bar
REACH_Y = HANDLE[1] + 0.022  # the hooks past the bar, short of the front
PULL_Y = HANDLE[1] - 0.13
DRAWER_QPOS = 5  # after the robot's three slides and two fingers

WORLD = f"""
    <geom name="cabinet" type="box" size="0.25 0.2 0.3" pos="0 {FRONT_Y + 0.21} 0.45" rgba="0.55 0.4 0.28 1"/>
    <body name="drawer" pos="0 {FRONT_Y} {HANDLE[2]}">
      <joint name="drawer" type="slide" axis="0 -1 0" range="0 {MAX_OPENING}" damping="10" armature="0.1"/>
      <geom name="drawer_front" type="box" size="0.15 0.01 0.07" pos="0 0.01 0" rgba="0.85 0.72 0.5 1" mass="0.3"/>
      <geom name="drawer_side_l" type="box" size="0.005 0.15 0.05" pos="-0.14 0.16 0" rgba="0.75 0.62 0.42 1" mass="0.05"/>
      <geom name="drawer_side_r" type="box" size="0.005 0.15 0.05" pos="0.14 0.16 0" rgba="0.75 0.62 0.42 1" mass="0.05"/>
      {stretch.bar_handle_xml(HANDLE[0], STANDOFF, BAR_HALF_LENGTH, BAR_RADIUS)}
    </body>
"""
PAIRS = stretch.bar_handle_pairs("drawer_front")
XML = stretch.scene_xml("drawer_open", WORLD, pairs=PAIRS, gripper=True)

DEMO_PLACEMENTS = np.array([[0.0, 0.0]])
# Ten start poses over the region, each at least twice the tolerance from the demo's
# (|offset / TOLERANCE| >= 2): the replay's hooks close beside, above or below the bar.
EVAL_PLACEMENTS = np.array([
    [-0.035, 0.03], [0.0, 0.045], [0.035, 0.03], [-0.035, 0.0], [0.035, 0.0],
    [-0.035, -0.03], [0.0, -0.045], [0.035, -0.03], [-0.02, 0.035], [0.02, -0.035],
])


def opening(data):
    """How far the drawer is open (metres)."""
    return data.qpos[DRAWER_QPOS]


def grasp_point():
    """Where the tip goes to hook the bar: past it, at its middle."""
    return jnp.array([HANDLE[0], REACH_Y, HANDLE[2]])


@dataclasses.dataclass(frozen=True)
class DrawerOpen(StretchTask):
    name: str = "drawer_open"
    xml: str = XML
    camera: str = "gripper_cam"
    action_size: int = 4
    episode_length: int = EPISODE
    substeps: int = 10
    guide_mask: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 0.0, 1.0, 0.0]))
    semi_guide_mask: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 1.0, 1.0, 0.0]))
    placement_low: np.ndarray = dataclasses.field(default_factory=lambda: -REGION.copy())
    placement_high: np.ndarray = dataclasses.field(default_factory=lambda: REGION.copy())
    demo_placements: np.ndarray = dataclasses.field(default_factory=lambda: DEMO_PLACEMENTS.copy())
    eval_placements: np.ndarray = dataclasses.field(default_factory=lambda: EVAL_PLACEMENTS.copy())
    base_policy: str = "openloop"
    # 2 cm would leave validation start poses only in the replay's own lateral band
    validation_distance: float = float(TOLERANCE.min())
    step_size: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([stretch.STEP_SIZE] * 3 + [stretch.GRIP_TRAVEL], np.float32))
    placement_axes: tuple = (0, 2)  # lateral (x) and lift (z)

    def success(self, mjx_model, data, placement):
        return opening(data) > SUCCESS_OPENING

    def expert_action(self, mjx_model, data, placement, t):
        """Open and line up in front of the bar, reach past it, close, pull back."""
        x, z = HANDLE[0], HANDLE[2]
        return stretch.hook_and_pull(data, t, jnp.array([x, APPROACH_Y, z]), jnp.array([x, REACH_Y, z]),
                                     jnp.array([x, PULL_Y, z]), EPISODE - 1 - t.astype(jnp.float32),
                                     APPROACH_END, REACH_END, CLOSE_END)

    def dense_reward(self, mjx_model, data, placement):
        """Minus the tip's distance to the grasp point while the drawer is shut, plus its
        opening (in units of 10 cm of the tip's path at the success opening)."""
        return stretch.reach_then_progress(data, grasp_point(), opening(data) / SUCCESS_OPENING)

    def state_features(self, mjx_model, data, placement):
        """Tip xyz from home and the start pose (centimetres), the grip and the drawer's
        opening (centimetres)."""
        tip = tip_position(data) - jnp.asarray(stretch.HOME_TIP)
        grip = data.qpos[4]
        return 100.0 * jnp.concatenate([tip, jnp.asarray(placement), grip[None], opening(data)[None]])
