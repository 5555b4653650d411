"""Bottle cap (Allegro-like hand): the middle finger turns a bottle's cap by 270 degrees
with three strokes.

The hand of `envs.tasks.hand` faces up; a small bottle stands on the palm, placed per
episode within 2.4 x 1.2 cm (x across the fingers, y along them).  Its cap turns on a
vertical hinge with friction and carries four radial tabs, 90 degrees apart.  The middle
finger curls back over the palm, comes down behind the cap beside its -x side, and
strokes towards the wrist: the tip catches the tab pointing at it and sweeps it round by a
quarter turn (anticlockwise from above: unscrewing), lifts, returns and strokes again.
The tip's line must pass between the cap's shell and the tabs' ends: a replay of the demo
turns caps within about 5 mm of the demo's along x (`TOLERANCE`); for a cap further from
the finger's line the tip grazes the tabs' ends and then misses them, for a nearer one it
strikes the shell and the tabs slip past.  Both are fixed by the middle finger's abduction
and two proximal flexions, the guided subspace.

Action: delta joint targets in [-1, 1]^16, 0.2 rad per unit per step (`envs.tasks.hand`).
48 steps.  Guided offsets: the middle finger's abduction, flex 1 and flex 2.
Semi-guided: the joints of the index, middle and ring fingers.
Success (final step): the cap turned by at least 250 degrees (270 less 20: each stroke
turns it by one tab's pitch, and the expert's three turn it by 275 to 290; a last stroke
held after two of its five steps leaves it at 245).
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from envs.tasks import hand
from envs.tasks.hand import HandTask

CAP_RADIUS = 0.01  # the cap's shell
CAP_HALF = 0.006  # its half height
CAP_Z = 0.028  # its centre above the palm, the tabs' height
TAB_RADIUS = 0.003
TAB_END = 0.02  # the tabs reach from inside the shell to 2 cm from the axis
N_TABS = 4
TAB_PHASE = np.radians(150.0)  # the first (red) tab's angle: 30 degrees short of facing the finger
FRICTION_TAB = 0.5
FRICTION_SHELL = 0.3
TURN = np.radians(270.0)
TURNED = np.radians(250.0)  # 270 degrees less 20
REGION_LOW = np.array([0.008, -0.011])
REGION_HIGH = np.array([0.032, 0.001])
# The replay of the demo turns the cap far enough from 6 mm nearer the finger's line to 2-4
# mm further (at the demo's y or nearer the wrist; 3 mm further from the wrist: -2 to +2 mm,
# 6 mm: nowhere); the eval placements keep twice this from the demo's.
TOLERANCE = 0.005
# The expert's plan for the middle fingertip, relative to the cap's axis: its line `STROKE_X`
# (on the -x side, between the shell and the tabs' ends), down at `START` beyond the axis,
# a stroke towards the wrist to `END` at the tabs' height, then up at `LIFT` and back.  The
# distal joint goes from F3_START to F3_END along the stroke (curled less, the tip reaches
# further back).
STROKE_X = -0.0175
START, END = 0.032, -0.018
LIFT = 0.055
F3_START, F3_END = 1.4, 0.9
APPROACH_STEPS, DOWN_STEPS, STROKE_STEPS, UP_STEPS, BACK_STEPS = 8, 2, 5, 2, 3
N_STROKES = 3
CYCLE = DOWN_STEPS + STROKE_STEPS + UP_STEPS + BACK_STEPS
_BOTTLE_QPOS = hand.N_JOINTS  # the bottle's two slides follow the hand's 16, then the cap's hinge
_CAP_QPOS = _BOTTLE_QPOS + 2
_STROKING = ("middle_distal", "middle_middle")


def _tabs_xml() -> str:
    lines = []
    for k in range(N_TABS):
        c, s = np.cos(TAB_PHASE + 2 * np.pi * k / N_TABS), np.sin(TAB_PHASE + 2 * np.pi * k / N_TABS)
        r0 = CAP_RADIUS - 0.002
        colour = "0.9 0.15 0.15 1" if k == 0 else "0.95 0.95 0.95 1"
        lines.append(f'<geom name="tab{k}" type="capsule" size="{TAB_RADIUS}" fromto="{r0 * c:.5f} {r0 * s:.5f} 0 '
                     f'{TAB_END * c:.5f} {TAB_END * s:.5f} 0" rgba="{colour}" mass="0.002"/>')
    return "\n        ".join(lines)


def _pairs_xml() -> str:
    f, g = FRICTION_TAB, FRICTION_SHELL
    pairs = [f'<pair geom1="tab{k}" geom2="{link}" friction="{f} {f} 0.005 0.0001 0.0001"/>'
             for k in range(N_TABS) for link in _STROKING]
    pairs += [f'<pair geom1="cap" geom2="{link}" friction="{g} {g} 0.005 0.0001 0.0001"/>' for link in _STROKING]
    return "\n    ".join(pairs)


# The hinge's damping is explicit under the hand scenes' Euler integrator
# (0.004 s x 0.01 / 0.0005 = 0.08).
# The shell's contact is a capsule (cheap against the finger's capsules; MJX's cylinder pairs
# are SDF), hidden in group 3 behind the visible cylinder.
XML = hand.scene_xml(
    "bottle_cap",
    camera='<camera name="front" pos="0.02 -0.11 0.17" xyaxes="1 0 0 0 0.786 0.618" fovy="45"/>',
    bodies=f"""
    <body name="bottle">
      <joint name="bottle_x" type="slide" axis="1 0 0" range="{REGION_LOW[0] - 0.005} {REGION_HIGH[0] + 0.005}" {hand.HELD_SLIDE}/>
      <joint name="bottle_y" type="slide" axis="0 1 0" range="{REGION_LOW[1] - 0.005} {REGION_HIGH[1] + 0.005}" {hand.HELD_SLIDE}/>
      <geom name="bottle" type="cylinder" size="0.016 0.007" pos="0 0 0.007" rgba="0.2 0.55 0.3 1" mass="0.05"/>
      <geom name="neck" type="cylinder" size="0.009 0.004" pos="0 0 0.018" rgba="0.2 0.55 0.3 1" mass="0"/>
      <body name="cap" pos="0 0 {CAP_Z}">
        <joint name="cap" axis="0 0 1" limited="false" damping="0.01" frictionloss="0.003" armature="0.0005"/>
        <geom name="cap_shell" type="cylinder" size="{CAP_RADIUS} {CAP_HALF}" rgba="0.25 0.35 0.8 1" mass="0.01"/>
        <geom name="cap" type="capsule" size="{CAP_RADIUS} 0.004" group="3" mass="0"/>
        {_tabs_xml()}
        <geom name="mark" type="box" size="0.006 0.0025 0.0005" pos="0.004 0 {CAP_HALF}" rgba="0.95 0.8 0.1 1"
              mass="0"/>
      </body>
    </body>""",
    pairs=_pairs_xml())

DEMO_PLACEMENTS = np.array([[0.02, -0.005]])
# Placements 9 mm from every evaluation placement lie in a band around the demo's x, where
# the replay turns most caps itself; the validation sweep records its demo at the region's
# -x end instead, 1.1 cm or more from them along x.
VALIDATION_DEMO_PLACEMENTS = np.array([[REGION_LOW[0], -0.005]])
# Ten fixed evaluation placements at the region's two ends along x, each at least twice the
# tolerance (1 cm) from the demo's, spread across y (the band between is the replay's own).
EVAL_PLACEMENTS = np.array([
    [0.008, -0.011], [0.008, -0.005], [0.008, 0.001], [0.01, -0.008], [0.01, -0.002],
    [0.032, -0.011], [0.032, -0.005], [0.032, 0.001], [0.03, -0.008], [0.03, -0.002],
])


def cap_angle(data):
    """The cap's turn (radians, anticlockwise from above) since the episode began."""
    return data.qpos[_CAP_QPOS]


def tip_to_joints(tip, flex3):
    """The middle finger's four joint targets that put its tip at `tip` (x, y, z) behind its
    root: the abduction turns the finger's plane onto the point, then `hand.finger_ik`."""
    dx, dy = tip[0], tip[1] - hand.FINGER_ROOT_Y  # the middle finger's root is at x = 0
    abd = jnp.arctan2(dx, -dy)
    reach = hand.FINGER_ROOT_Y - jnp.hypot(dx, dy)
    return jnp.concatenate([abd[None], hand.finger_ik(jnp.stack([reach, tip[2]]), flex3)])


def tip_plan(placement, t):
    """The middle fingertip's target (x, y, z) and distal flexion after step t (from
    APPROACH_STEPS on), and the lifted start point that the approach ends at."""
    x = placement[0] + STROKE_X
    start = jnp.stack([x, placement[1] + START, CAP_Z])
    end = jnp.stack([x, placement[1] + END, CAP_Z])
    up_end = jnp.stack([x, placement[1] + END + 0.01, LIFT])
    up_start = jnp.stack([x, placement[1] + START + 0.005, LIFT])
    k = jnp.mod(t - APPROACH_STEPS, CYCLE)
    down = jnp.clip((k + 1) / DOWN_STEPS, 0, 1)
    stroke = jnp.clip((k + 1 - DOWN_STEPS) / STROKE_STEPS, 0, 1)
    up = jnp.clip((k + 1 - DOWN_STEPS - STROKE_STEPS) / UP_STEPS, 0, 1)
    back = jnp.clip((k + 1 - DOWN_STEPS - STROKE_STEPS - UP_STEPS) / BACK_STEPS, 0, 1)
    tip = jnp.where(k < DOWN_STEPS, (1 - down) * up_start + down * start,
                    jnp.where(k < DOWN_STEPS + STROKE_STEPS, (1 - stroke) * start + stroke * end,
                              jnp.where(k < CYCLE - BACK_STEPS, (1 - up) * end + up * up_end,
                                        (1 - back) * up_end + back * up_start)))
    tip = jnp.where(t >= APPROACH_STEPS + N_STROKES * CYCLE, up_start, tip)
    along = jnp.clip((start[1] - tip[1]) / (START - END), 0.0, 1.0)
    return tip, (1 - along) * F3_START + along * F3_END, up_start


def joint_targets(placement, t):
    """All 16 servo targets after step t: the middle finger's, the rest at home."""
    placement = jnp.asarray(placement, jnp.float32)
    tip, flex3, up_start = tip_plan(placement, t)
    approach = (t + 1.0) / APPROACH_STEPS * tip_to_joints(up_start, F3_START)
    middle = jnp.where(t < APPROACH_STEPS, approach, tip_to_joints(tip, flex3))
    return jnp.concatenate([jnp.zeros(4), middle, jnp.zeros(8)])


@dataclasses.dataclass(frozen=True)
class BottleCap(HandTask):
    name: str = "bottle_cap"
    xml: str = XML
    camera: str = "front"
    action_size: int = hand.N_JOINTS
    episode_length: int = 48
    substeps: int = 10
    guide_mask: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([0] * 4 + [1, 1, 1, 0] + [0] * 8, np.float64))
    semi_guide_mask: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([1, 1, 1, 1] * 3 + [0] * 4, np.float64))
    placement_low: np.ndarray = dataclasses.field(default_factory=lambda: REGION_LOW.copy())
    placement_high: np.ndarray = dataclasses.field(default_factory=lambda: REGION_HIGH.copy())
    demo_placements: np.ndarray = dataclasses.field(default_factory=lambda: DEMO_PLACEMENTS.copy())
    eval_placements: np.ndarray = dataclasses.field(default_factory=lambda: EVAL_PLACEMENTS.copy())
    validation_demo_placements: np.ndarray = dataclasses.field(
        default_factory=lambda: VALIDATION_DEMO_PLACEMENTS.copy(), repr=False)
    # The region is 2.4 cm across: no placement is 2 cm from every evaluation placement.
    validation_distance: float = 0.009
    base_policy: str = "openloop"
    seed_frames: int = 200  # the paper's on the hand
    step_size: float = hand.STEP_SIZE

    def apply_placement(self, mj_model, mjx_model, data, placement):
        return data.replace(qpos=data.qpos.at[_BOTTLE_QPOS:_BOTTLE_QPOS + 2].set(placement))

    def success(self, mjx_model, data, placement):
        return cap_angle(data) >= TURNED

    def expert_action(self, mjx_model, data, placement, t):
        """Steer the servo targets onto `joint_targets` for this step."""
        goal = joint_targets(placement, t.astype(jnp.float32))
        lo, hi = mjx_model.actuator_ctrlrange[:, 0], mjx_model.actuator_ctrlrange[:, 1]
        return jnp.clip((jnp.clip(goal, lo, hi) - data.ctrl) / self.step_size, -1.0, 1.0)

    def dense_reward(self, mjx_model, data, placement):
        """The turn still missing, in units of 270 degrees, from 1 down to 0 (not below:
        turning further earns nothing), negated (privileged)."""
        return -jnp.clip(1.0 - cap_angle(data) / TURN, 0.0, 1.0)

    def state_features(self, mjx_model, data, placement):
        """The 16 joint angles, the four fingertips (cm, from the palm's centre), the cap's
        turn (cos, sin and in units of 270 degrees) and the bottle's placement (cm)."""
        angle = cap_angle(data)
        tips = hand.tip_positions(data).reshape(-1)
        return jnp.concatenate([data.qpos[:hand.N_JOINTS], 100.0 * tips,
                                jnp.stack([jnp.cos(angle), jnp.sin(angle), angle / TURN]),
                                100.0 * jnp.asarray(placement)])
