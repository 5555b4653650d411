"""Light switch (Stretch-like): the closed gripper presses a rocker switch off.

A rocker on a wall plate, on a hinge about x: it starts on, its upper half tilted out of
the plate by `ON_ANGLE`; pressing the upper half in tilts it past its middle to `OFF_ANGLE`
(the hinge's limit), where it stays (no spring, no gravity).  The upper half is amber and
the lower grey, so the tilt shows in the egocentric camera's shading and silhouette.  The
closed fingers' hooks are the only colliders on the robot, against the rocker's two halves,
the plate and the wall.  A press on the lower half (already in) or on the plate beside or
above the rocker leaves it on.

What varies: the robot's start pose, lateral (base x, +-4 cm) and lift (z, +-3.5 cm).  The
gripper's front is 4 cm wide against the rocker's 3 cm, so a press lands on the rocker
within 3.5 cm laterally; the lift must put the hooks on the upper half, within about 1.2 cm
of its middle (`TOLERANCE`): the lift is the precise axis.

Action: Δ(x, y, z) of the gripper in [-1, 1]^3, 2.5 cm per unit per step (peg-in-cup's), on
the slides' targets (the authors' light-switch action is 3-D).  18 steps: approach (9),
press (5), back off (4).  Guided offsets x and z (the start pose's axes); semi-guided all
three.  Success (final step): the rocker's angle below `SUCCESS_ANGLE`, past its middle.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from envs.tasks import stretch
from envs.tasks.stretch import StretchTask, tip_position

WALL_Y = 0.5  # the wall's face
SWITCH = np.array([0.03, WALL_Y - 0.012, 0.6])  # the rocker's hinge
PLATE_FRONT = WALL_Y - 0.008
ROCKER_HALF = np.array([0.015, 0.005, 0.025])  # the whole rocker (two halves along z)
ON_ANGLE, OFF_ANGLE = 0.25, -0.25  # radians about +x; positive tilts the upper half out
SUCCESS_ANGLE = -0.1
PRESS_HEIGHT = 0.013  # the hooks' height above the hinge when pressing: the upper half's middle
TOLERANCE = np.array([0.035, 0.012])  # lateral and lift: how far off a press still flips it
REGION = np.array([0.04, 0.035])
APPROACH_STEPS, PRESS_END, EPISODE = 9, 14, 18
APPROACH_Y = WALL_Y - 0.065  # the tip's y before and after the press
PRESS_Y = WALL_Y - 0.010  # the tip's target while pressing (the servo's force limit stops it at the rocker)

_HOOKS = ("hook_left", "hook_right")
_TARGETS = ("rocker_top", "rocker_bottom", "plate", "wall")

WORLD = f"""
    <geom name="wall" type="box" size="1.0 0.05 0.6" pos="0 {WALL_Y + 0.05} 0.6" rgba="0.82 0.8 0.74 1"/>
    <geom name="plate" type="box" size="0.03 0.004 0.045" pos="{SWITCH[0]} {WALL_Y - 0.004} {SWITCH[2]}"
          rgba="0.97 0.97 0.97 1"/>
    <body name="rocker" pos="{SWITCH[0]} {SWITCH[1]} {SWITCH[2]}" euler="{np.degrees(ON_ANGLE):.3f} 0 0">
      <joint name="rocker" type="hinge" axis="1 0 0" range="{np.degrees(OFF_ANGLE - ON_ANGLE):.3f} 0"
             damping="0.01" armature="0.0002"/>
      <geom name="rocker_top" type="box" size="{ROCKER_HALF[0]} {ROCKER_HALF[1]} {ROCKER_HALF[2] / 2}"
            pos="0 0 {ROCKER_HALF[2] / 2}" rgba="0.95 0.6 0.15 1" mass="0.005"/>
      <geom name="rocker_bottom" type="box" size="{ROCKER_HALF[0]} {ROCKER_HALF[1]} {ROCKER_HALF[2] / 2}"
            pos="0 0 {-ROCKER_HALF[2] / 2}" rgba="0.45 0.45 0.48 1" mass="0.005"/>
    </body>
"""
PAIRS = "\n    ".join(f'<pair geom1="{h}" geom2="{g}"/>' for h in _HOOKS for g in _TARGETS)
XML = stretch.scene_xml("light_switch", WORLD, pairs=PAIRS)
ROCKER_QPOS = 3  # after the robot's three slides; 0 is on (the body's own tilt), the range runs to off

DEMO_PLACEMENTS = np.array([[0.0, 0.0]])
# Ten start poses over the region, each at least twice the tolerance from the demo's
# (|offset / TOLERANCE| >= 2): the replayed press lands on the plate or the lower half.
EVAL_PLACEMENTS = np.array([
    [-0.035, 0.03], [0.0, 0.03], [0.035, 0.03], [-0.02, 0.025], [0.02, 0.026],
    [-0.035, -0.03], [0.0, -0.03], [0.035, -0.03], [-0.015, -0.025], [0.018, -0.027],
])


def rocker_angle(data):
    """The rocker's tilt (radians, positive: the upper half out)."""
    return ON_ANGLE + data.qpos[ROCKER_QPOS]


def press_point():
    """Where the tip presses: the rocker's upper half, at the plate's face."""
    return jnp.array([SWITCH[0], PRESS_Y, SWITCH[2] + PRESS_HEIGHT])


@dataclasses.dataclass(frozen=True)
class LightSwitch(StretchTask):
    name: str = "light_switch"
    xml: str = XML
    camera: str = "gripper_cam"
    action_size: int = 3
    episode_length: int = EPISODE
    substeps: int = 10
    guide_mask: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 0.0, 1.0]))
    semi_guide_mask: np.ndarray = dataclasses.field(default_factory=lambda: np.ones(3))
    placement_low: np.ndarray = dataclasses.field(default_factory=lambda: -REGION.copy())
    placement_high: np.ndarray = dataclasses.field(default_factory=lambda: REGION.copy())
    demo_placements: np.ndarray = dataclasses.field(default_factory=lambda: DEMO_PLACEMENTS.copy())
    eval_placements: np.ndarray = dataclasses.field(default_factory=lambda: EVAL_PLACEMENTS.copy())
    base_policy: str = "openloop"
    # 2 cm would leave validation start poses only in the replay's own band of lift
    validation_distance: float = float(TOLERANCE.min())
    step_size: float = stretch.STEP_SIZE
    placement_axes: tuple = (0, 2)  # lateral (x) and lift (z)

    def success(self, mjx_model, data, placement):
        return rocker_angle(data) < SUCCESS_ANGLE

    def expert_action(self, mjx_model, data, placement, t):
        """Plan on the servo targets (the commanded tip): line up in front of the upper
        half over the approach, press, back off."""
        cmd = jnp.asarray(stretch.HOME_TIP) + data.ctrl  # action order (x, y, z)
        goal = press_point()
        t = t.astype(jnp.float32)
        approach = jnp.array([goal[0], APPROACH_Y, goal[2]])
        y_goal = jnp.where(t < APPROACH_STEPS, APPROACH_Y, jnp.where(t < PRESS_END, PRESS_Y, APPROACH_Y))
        span = jnp.where(t < APPROACH_STEPS, APPROACH_STEPS - t,
                         jnp.where(t < PRESS_END, jnp.maximum(PRESS_END - 2 - t, 1.0), 1.0))
        target = jnp.array([approach[0], y_goal, approach[2]])
        delta = (target - cmd) / jnp.maximum(span, 1.0)
        return jnp.clip(delta / self.step_size, -1.0, 1.0)

    def dense_reward(self, mjx_model, data, placement):
        """Minus the tip's distance to the press point while the rocker is on, plus the
        rocker's progress towards off (in units of 10 cm of the tip's path)."""
        return stretch.reach_then_progress(data, press_point(), (ON_ANGLE - rocker_angle(data)) / (ON_ANGLE - OFF_ANGLE))

    def state_features(self, mjx_model, data, placement):
        """Tip xyz from home and the start pose (centimetres), the rocker's angle (radians)."""
        tip = tip_position(data) - jnp.asarray(stretch.HOME_TIP)
        return jnp.concatenate([100.0 * tip, 100.0 * jnp.asarray(placement), rocker_angle(data)[None]])
