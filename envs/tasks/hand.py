"""The Allegro-like hand that the hand's tasks share: a static palm facing up, three
fingers (index, middle, ring) and an opposed thumb, four hinge joints each, position
servos on all 16.

Fingers lie flat along +y from the palm's far edge; each has an abduction joint (about
z) and three flexion joints (about x) that curl it up and back over the palm.  The thumb
lies along -x from the palm's side, with a yaw (about z) that swings it towards the
fingers and three flexion joints (about y) that curl it over the palm.  Links are
capsules; collisions are explicit pairs that a task declares (`HandTask.pairs`), so a
scene pays only for the contacts it needs.

Action: delta joint targets in [-1, 1]^16, `STEP_SIZE` radians per unit per step, added
to the servos' targets (as the arm's delta positions, so a residual offset accumulates).
The authors' 12-D fingertip positions through an IK would put an IK in every step; joint
deltas keep the step a plain servo update and the guided subspace a set of joints.
Joint order: index, middle, ring, thumb; per finger (abduction or yaw, flex 1, 2, 3).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.core import DeltaTargetTask

STEP_SIZE = 0.2  # radians per unit action per step
PALM_HALF = np.array([0.045, 0.06, 0.01])  # the palm box's half-extents; its top face is z = 0
PALM_CENTRE_Y = -0.01  # the palm spans y in [-0.07, 0.05]; the fingers' roots are on its far edge
FINGER_ROOT_Y = PALM_CENTRE_Y + PALM_HALF[1]
LINK_RADIUS = 0.009
FINGER_LINKS = (0.045, 0.03, 0.026)  # proximal, middle, distal
THUMB_LINKS = (0.035, 0.03, 0.026)
FINGERS = {"index": 0.03, "middle": 0.0, "ring": -0.03}  # x of each finger's root on the far edge
THUMB_ROOT = np.array([-PALM_HALF[0], -0.015])  # x, y of the thumb's root on the palm's side
N_JOINTS = 16
# Joint ranges (radians): abduction / yaw, then the three flexions.
FINGER_RANGE = np.array([[-0.3, 0.3], [-0.3, 2.3], [0.0, 1.9], [0.0, 1.7]])
THUMB_RANGE = np.array([[-0.2, 1.4], [-0.3, 1.6], [0.0, 1.8], [0.0, 1.7]])
JOINT_RANGE = np.concatenate([FINGER_RANGE] * 3 + [THUMB_RANGE])


def joint_names() -> list[str]:
    return [f"{f}_{j}" for f in (*FINGERS, "thumb") for j in ("abd", "flex1", "flex2", "flex3")]


def link_names() -> list[str]:
    """The collision capsules' names, per finger from root to tip."""
    return [f"{f}_{k}" for f in (*FINGERS, "thumb") for k in ("proximal", "middle", "distal")]


def _chain(prefix, links, axis, direction, ranges):
    """One finger's nested bodies: the first body carries the abduction / yaw joint and
    the first flexion, then one body per further link; capsules along `direction`."""
    d = np.asarray(direction, float)
    lines, closes = [], []
    for k, (name, length) in enumerate(zip(("proximal", "middle", "distal"), links)):
        if k:
            lines.append(f'<body name="{prefix}_{name}" pos="{" ".join(f"{v:.4f}" for v in d * links[k - 1])}">')
        jname = f"{prefix}_flex{k + 1}"
        lo, hi = ranges[k + 1]
        lines.append(f'  <joint name="{jname}" axis="{axis}" range="{lo} {hi}"/>')
        end = " ".join(f"{v:.4f}" for v in d * length)
        lines.append(f'  <geom name="{prefix}_{name}" type="capsule" size="{LINK_RADIUS}" fromto="0 0 0 {end}" '
                     f'rgba="0.15 0.15 0.17 1" mass="0.015"/>')
        if k == 2:
            lines.append(f'  <site name="{prefix}_tip" pos="{end}" group="4"/>')
            lines.append(f'  <geom name="{prefix}_nail" type="sphere" size="{LINK_RADIUS * 1.02:.5f}" pos="{end}" '
                         f'rgba="0.9 0.9 0.92 1" mass="0"/>')
        if k:
            closes.append("</body>")
    return "\n".join(lines + closes[::-1])


def hand_xml() -> str:
    """The hand's bodies, for a scene's worldbody."""
    z = -LINK_RADIUS
    parts = [f'<geom name="palm" type="box" size="{PALM_HALF[0]} {PALM_HALF[1]} {PALM_HALF[2]}" '
             f'pos="0 {PALM_CENTRE_Y} {-PALM_HALF[2]}" rgba="0.2 0.2 0.22 1"/>',
             f'<geom name="wrist" type="box" size="0.03 0.02 0.015" pos="0 {PALM_CENTRE_Y - PALM_HALF[1] - 0.02} -0.015" '
             f'rgba="0.6 0.6 0.62 1"/>']
    for name, x in FINGERS.items():
        lo, hi = FINGER_RANGE[0]
        parts.append(f'<body name="{name}_root" pos="{x} {FINGER_ROOT_Y} {z}" gravcomp="1">\n'
                     f'  <joint name="{name}_abd" axis="0 0 1" range="{lo} {hi}"/>\n'
                     + _chain(name, FINGER_LINKS, "1 0 0", (0, 1, 0), FINGER_RANGE) + "\n</body>")
    lo, hi = THUMB_RANGE[0]
    parts.append(f'<body name="thumb_root" pos="{THUMB_ROOT[0]} {THUMB_ROOT[1]} {z}" gravcomp="1">\n'
                 f'  <joint name="thumb_abd" axis="0 0 1" range="{lo} {hi}"/>\n'
                 + _chain("thumb", THUMB_LINKS, "0 1 0", (-1, 0, 0), THUMB_RANGE) + "\n</body>")
    return "\n".join(parts)


def actuators_xml() -> str:
    return "\n".join(f'<position name="a_{j}" joint="{j}" ctrlrange="{lo} {hi}"/>'
                     for j, (lo, hi) in zip(joint_names(), JOINT_RANGE))


HAND_DEFAULTS = """
    <geom contype="0" conaffinity="0" friction="0.6 0.005 0.0001"/>
    <joint type="hinge" damping="0.03" armature="0.001" limited="true"/>
    <position kp="1.0" ctrllimited="true"/>
"""


# Slide joints that hold a placed body (bottle, stand) where reset puts it: MJX moves a mocap
# body but not the bodies on it (docs/bottle-cap.md); their dry friction is far above a
# finger's push.
HELD_SLIDE = 'damping="1000" armature="10" frictionloss="100"'


def scene_xml(model: str, *, camera: str, bodies: str, pairs: str) -> str:
    """A hand scene's MJCF: the hand on a floor under one light, the task's `camera` element,
    `bodies` and contact `pairs`, and the 16 servos.  Euler with explicit damping: one
    Cholesky factorisation per step fewer than implicitfast (the scenes were calibrated on
    it after implicitfast's batches of 64 hung XLA:CPU, docs/cube-flip.md)."""
    return f"""
<mujoco model="{model}">
  <compiler angle="radian"/>
  <option timestep="0.004" integrator="Euler">
    <flag eulerdamp="disable"/>
  </option>
  <default>{HAND_DEFAULTS}</default>
  <worldbody>
    <light name="sun" pos="0.2 -0.3 0.8" dir="-0.25 0.33 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" size="0.5 0.5 0.02" pos="0 0 -0.1" rgba="0.55 0.45 0.35 1"/>
    {camera}
    {hand_xml()}
    {bodies}
  </worldbody>
  <contact>
    {pairs}
  </contact>
  <actuator>
    {actuators_xml()}
  </actuator>
</mujoco>
"""


def finger_fk(flex) -> jnp.ndarray:
    """A finger's tip (y, z) for its three flexion angles [..., 3], at zero abduction."""
    phi = jnp.cumsum(jnp.asarray(flex), axis=-1)
    lengths = jnp.asarray(FINGER_LINKS)
    return jnp.stack([FINGER_ROOT_Y + jnp.sum(lengths * jnp.cos(phi), -1),
                      -LINK_RADIUS + jnp.sum(lengths * jnp.sin(phi), -1)], -1)


def two_link_ik(v, l1, l2):
    """The first angle and the elbow (positive: curled up) that put a two-link chain's end
    at v (2-D, from its root); a point out of reach is moved to the reach's edge."""
    dist = jnp.clip(jnp.linalg.norm(v), jnp.abs(l1 - l2) + 1e-4, l1 + l2 - 1e-4)
    elbow = jnp.arccos(jnp.clip((dist ** 2 - l1 ** 2 - l2 ** 2) / (2 * l1 * l2), -1.0, 1.0))
    return jnp.arctan2(v[1], v[0]) - jnp.arctan2(l2 * jnp.sin(elbow), l1 + l2 * jnp.cos(elbow)), elbow


def finger_ik(tip_yz, flex3) -> jnp.ndarray:
    """The three flexion angles that put a finger's tip at (y, z) with the last joint held
    at `flex3` (the middle and distal links then act as one rigid link), curled up and
    back over the palm; clipped to the joints' ranges (so an unreachable point is missed)."""
    l1, l2, l3 = FINGER_LINKS
    ox, oy = l2 + l3 * jnp.cos(flex3), l3 * jnp.sin(flex3)
    l23, bend = jnp.hypot(ox, oy), jnp.arctan2(oy, ox)
    first, elbow = two_link_ik(jnp.asarray(tip_yz) - jnp.array([FINGER_ROOT_Y, -LINK_RADIUS]), l1, l23)
    flex = jnp.stack([first, elbow - bend, jnp.asarray(flex3, jnp.float32)])
    return jnp.clip(flex, FINGER_RANGE[1:, 0], FINGER_RANGE[1:, 1])


def tip_positions(data) -> jnp.ndarray:
    """The four fingertips' xyz [4, 3] (index, middle, ring, thumb): the scene's first sites."""
    return data.site_xpos[:4]


class HandTask(DeltaTargetTask):
    """A hand task: delta joint targets (`DeltaTargetTask`); the hand's 16 joints come first
    in qpos.  A subclass declares `step_size` (radians per unit action per step) among its
    fields, and `tip_step` (metres per unit per step) when `tip_actions`.

    With `tip_actions`, each finger's flex-1 and flex-2 entries move its fingertip's target
    in the finger's plane (y, z) by `tip_step` per unit instead, turned into the two
    flexions by `finger_ik` with the finger's distal target held; its abduction, distal
    flexion and the thumb stay delta joint targets.  A placement's shift is then a shift of
    the tip's path, not a time-varying joint offset."""
    tip_actions = False
    tip_step = 0.01

    def action_to_ctrl(self, mjx_model, data, action):
        if not self.tip_actions:
            return super().action_to_ctrl(mjx_model, data, action)
        lo, hi = mjx_model.actuator_ctrlrange[:, 0], mjx_model.actuator_ctrlrange[:, 1]
        joint = jnp.clip(data.ctrl + self.step_size * action, lo, hi).reshape(4, 4)
        fingers = data.ctrl.reshape(4, 4)[:3]
        tips = finger_fk(fingers[:, 1:]) + self.tip_step * action.reshape(4, 4)[:3, 1:3]
        flex12 = jax.vmap(finger_ik)(tips, joint[:3, 3])[:, :2]
        return jnp.clip(joint.at[:3, 1:3].set(flex12).reshape(-1), lo, hi)

    def joints_to_action(self, mjx_model, data, goal):
        """The action in [-1, 1]^16 that steers the servo targets onto joint targets `goal`."""
        lo, hi = mjx_model.actuator_ctrlrange[:, 0], mjx_model.actuator_ctrlrange[:, 1]
        goal = jnp.clip(goal, lo, hi)
        action = (goal - data.ctrl) / self.step_size
        if self.tip_actions:
            tip_move = finger_fk(goal.reshape(4, 4)[:3, 1:]) - finger_fk(data.ctrl.reshape(4, 4)[:3, 1:])
            action = action.reshape(4, 4).at[:3, 1:3].set(tip_move / self.tip_step).reshape(-1)
        return jnp.clip(action, -1.0, 1.0)
