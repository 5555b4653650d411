"""Door opening (Stretch-like): the gripper hooks a cupboard door's handle and swings it open.

A cupboard against the far wall with one door on a vertical hinge at its left edge
(opening towards the robot; its joint is the angle in radians).  The handle is a vertical
bar near the door's free edge, standing off it by `STANDOFF`, as the drawer's.  The expert
opens the gripper, lines up in front of the bar, extends until the hooks are past it,
closes them behind it and pulls along the handle's arc about the hinge: the bar rides in
the closed hooks (contact alone).  The robot's colliders are its fingers and hooks, against
the bar and the door's face.

What varies: the robot's start pose, lateral (base x, +-4 cm) and lift (z, +-5 cm): the
drawer's region, tolerance and evaluation start poses (`DrawerOpen`'s; the bar and the
replay's misses are the same, measured on both scenes): the replayed hooks catch the bar
within `TOLERANCE` of the demo's start pose and close beside, above or below it further
off.

Action: Δ(x, y, z) of the gripper, 2.5 cm per unit per step, and the grip: the authors'
4-D Stretch action.  25 steps: open and approach (8), reach past the bar (4), close (2),
pull along the arc (11).  Guided offsets x and z (the start pose's axes); semi-guided x, y,
z; unguided all four.  Success (final step): the door open by more than `SUCCESS_ANGLE`.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from envs.tasks import stretch
# the drawer's bar, its tolerance and evaluation start poses are the door's too
from envs.tasks.drawer_open import BAR_HALF_LENGTH, BAR_RADIUS, EVAL_PLACEMENTS, STANDOFF, TOLERANCE, DrawerOpen  # noqa: F401
from envs.tasks.stretch import tip_position

FRONT_Y = 0.5  # the shut door's face
HINGE = np.array([-0.12, FRONT_Y, stretch.HOME_TIP[2]])  # the hinge's axis (x, y) and the door's centre height
HANDLE_X = 0.15  # the bar's axis from the hinge along the shut door
HANDLE = HINGE + np.array([HANDLE_X, -STANDOFF, 0.0])  # the shut door's bar: axis (x, y), centre height
MAX_ANGLE = np.pi / 2
SUCCESS_ANGLE = 0.35  # 20 degrees
PULL_ANGLE = 0.6  # where the expert's pull ends
APPROACH_END, REACH_END, CLOSE_END, EPISODE = 8, 12, 14, 25
APPROACH_Y = HANDLE[1] - 0.045  # the tip's y in front of the bar
REACH = 0.022  # how far past the bar's axis the tip reaches
DOOR_QPOS = 5  # after the robot's three slides and two fingers

WORLD = f"""
    <geom name="cupboard" type="box" size="0.25 0.2 0.3" pos="0 {FRONT_Y + 0.21} 0.45" rgba="0.55 0.4 0.28 1"/>
    <body name="door" pos="{HINGE[0]} {FRONT_Y} {HINGE[2]}">
      <joint name="door" type="hinge" axis="0 0 -1" range="0 {np.degrees(MAX_ANGLE):.1f}" damping="0.5" armature="0.01"/>
      <geom name="door_panel" type="box" size="0.12 0.01 0.14" pos="0.12 0.01 0" rgba="0.85 0.72 0.5 1" mass="0.5"/>
      {stretch.bar_handle_xml(HANDLE_X, STANDOFF, BAR_HALF_LENGTH, BAR_RADIUS)}
    </body>
"""
PAIRS = stretch.bar_handle_pairs("door_panel")
XML = stretch.scene_xml("door_open", WORLD, pairs=PAIRS, gripper=True)


def door_angle(data):
    """How far the door is open (radians)."""
    return data.qpos[DOOR_QPOS]


def hooked_tip(angle):
    """The tip's goal with the hooks behind the bar of the door open by `angle`: `REACH`
    past the bar's axis, towards the door's face."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    local_x, local_y = HANDLE_X, -STANDOFF + REACH  # in the shut door's frame, from the hinge
    # the hinge turns about -z: the free edge swings towards -y (the robot)
    return jnp.array([HINGE[0] + local_x * c + local_y * s, HINGE[1] - local_x * s + local_y * c, HINGE[2]])


def grasp_point():
    """Where the tip goes to hook the bar of the shut door."""
    return hooked_tip(0.0)


@dataclasses.dataclass(frozen=True)
class DoorOpen(DrawerOpen):
    # the drawer's task (action, start poses, guidance, evaluation set) on a hinged door;
    # no docstring of its own: the task list (`--list`) reads the module's first line
    name: str = "door_open"
    xml: str = XML
    episode_length: int = EPISODE

    def success(self, mjx_model, data, placement):
        return door_angle(data) > SUCCESS_ANGLE

    def expert_action(self, mjx_model, data, placement, t):
        """Open and line up in front of the bar, reach past it, close, then pull along the
        handle's arc, a step's share of `PULL_ANGLE` at a time."""
        approach = jnp.array([HANDLE[0], APPROACH_Y, HANDLE[2]])
        pulled = jnp.clip((t + 1 - CLOSE_END) / (EPISODE - 1 - CLOSE_END), 0.0, 1.0) * PULL_ANGLE
        return stretch.hook_and_pull(data, t, approach, grasp_point(), hooked_tip(pulled), 1.0,
                                     APPROACH_END, REACH_END, CLOSE_END)

    def dense_reward(self, mjx_model, data, placement):
        """Minus the tip's distance to the hooked point while the door is shut, plus its
        angle (in units of 10 cm of the tip's path at the success angle)."""
        return stretch.reach_then_progress(data, grasp_point(), door_angle(data) / SUCCESS_ANGLE)

    def state_features(self, mjx_model, data, placement):
        """Tip xyz from home, the start pose and the grip (centimetres), the door's angle
        (degrees)."""
        tip = tip_position(data) - jnp.asarray(stretch.HOME_TIP)
        grip = data.qpos[4]
        return jnp.concatenate([100.0 * tip, 100.0 * jnp.asarray(placement), 100.0 * grip[None],
                                jnp.degrees(door_angle(data))[None]])
