"""Bill pick (Allegro-like hand): the index and middle fingers slide a thin bill to a
stand's edge, then the thumb pinches the overhang against them and lifts it clear.

The hand of `envs.tasks.hand` faces up; a raised stand (blue) holds a bill (green, 4 x 7
cm, 1.5 mm thick), placed per episode within 6 mm x 1.5 cm (x across the fingers, y along
them): stand and bill together, the bill 2 mm in from the stand's near edge (towards the
wrist).  The index and middle fingers come down on the bill's far part and pull it towards
the wrist until 2.7 cm of it overhangs the edge, lift, and lay their distal links flat over
the overhang; the thumb, curled with its plane yawed out past the bill, yaws in under the
overhang 1.4 cm from the stand's edge, rises into the bill and pinches it against the two
distal links, and thumb and fingers lift it.  The pinch must land in the strip between the
stand's edge (the thumb has contacts with the stand) and the bill's near edge: a replay of
the demo lifts bills within about 6 mm of the demo's along y (`TOLERANCE`); for a stand
nearer the fingers the thumb rises beyond the bill's near edge and misses it, for one
nearer the wrist it meets the stand's face.  Both are fixed by the thumb's yaw, the guided
subspace (one joint).

Action: delta joint targets in [-1, 1]^16, 0.2 rad per unit per step (`envs.tasks.hand`).
36 steps.  Guided offsets: the thumb's yaw.  Semi-guided: the thumb's four joints and the
index finger's.
Success (final step): the bill clear of the stand (its lowest corner 3 mm or more above
the stand's top) and held, the thumb's tip under it and the index's or middle's tip over
it, each within 2 cm of it.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from envs.tasks import hand
from envs.tasks.hand import HandTask

BILL_HALF = np.array([0.02, 0.035, 0.00075])  # 4 x 7 cm, 1.5 mm thick
BILL_MASS = 0.003  # lighter bills sink into their soft contacts under the fingers' press
STAND_TOP = 0.035  # the stand's top above the palm: the thumb's tip fits under the bill
STAND_HALF = np.array([0.024, 0.0375])  # across and along the fingers: the whole bill at the start
BILL_IN = 0.002  # the bill's near edge starts this far in from the stand's near edge
FRICTION_FINGER = 1.5  # bill on fingers and thumb; on the stand 0.3, so the bill slides with the tips
FRICTION_STAND = 0.3
LIFTED = 0.003  # the bill's lowest corner above the stand's top, for success
HELD = 0.02  # the thumb's and a finger's tips within this of the bill
REGION_LOW = np.array([0.005, 0.043])
REGION_HIGH = np.array([0.011, 0.058])
# The replay of the demo lifts bills from the demo's placement to 6-7 mm nearer the fingers
# (7 mm: at one x end only, 8 mm: nowhere); a demo at the region's far end, from 1 cm
# nearer the wrist; the eval placements keep twice this from the demo's.
TOLERANCE = 0.006
# The expert's plan.  The fingers' (world y, z; the same for every placement): the tips come
# down on the bill at TOUCH, pressing PRESS, and pull SLIDE towards the wrist (the bill
# follows by about 2.7 cm), the distal links then lie flat over the overhang with their tips
# at PAD_TIP.  The thumb's: its tip PINCH_RHO in from its root, yawed to PINCH_IN short of
# the stand's edge (the only placement-dependent part), up SQUEEZE into the bill, then the
# thumb and the fingers up by LIFT.
TOUCH = 0.062
PRESS = 0.005
FLEX3_SLIDE = 1.0
SLIDE = 0.037
PAD_TIP = -0.012
PAD_GAP = 0.001
PINCH_IN = 0.014
PINCH_RHO = 0.05
SQUEEZE = 0.008
LIFT = 0.008
LIFT_STEPS = 5
THUMB_FLEX3 = 0.3
YAW_OUT = -0.2  # the thumb's yaw while it curls: its plane beyond the bill's near edge
_STAND_QPOS = hand.N_JOINTS  # the stand's two slides follow the hand's 16, then the bill's free joint
_BILL_QPOS = _STAND_QPOS + 2
_PINCHING = ("index_distal", "middle_distal")
_THUMB = ("thumb_distal", "thumb_middle")
# Stiffer than the default: the bill squeezed between the stand, the tips and the thumb
# otherwise sinks millimetres into them.
_STIFF = 'solref="0.008 1" solimp="0.95 0.99 0.001"'


def _pairs_xml() -> str:
    f, g = FRICTION_FINGER, FRICTION_STAND
    pairs = [f'<pair geom1="bill" geom2="stand" friction="{g} {g} 0.005 0.0001 0.0001" {_STIFF}/>']
    pairs += [f'<pair geom1="bill" geom2="{link}" friction="{f} {f} 0.005 0.0001 0.0001" {_STIFF}/>'
              for link in _PINCHING + _THUMB]
    pairs += [f'<pair geom1="stand" geom2="{link}"/>' for link in _THUMB]
    return "\n    ".join(pairs)


XML = hand.scene_xml(
    "bill_pick",
    camera='<camera name="front" pos="0.02 -0.15 0.17" xyaxes="1 0 0 0 0.75 0.66" fovy="45"/>',
    bodies=f"""
    <body name="stand">
      <joint name="stand_x" type="slide" axis="1 0 0" range="-0.05 0.05" {hand.HELD_SLIDE}/>
      <joint name="stand_y" type="slide" axis="0 1 0" range="-0.05 0.05" {hand.HELD_SLIDE}/>
      <geom name="stand" type="box" size="{STAND_HALF[0]} {STAND_HALF[1]} {STAND_TOP / 2}"
            pos="0 {STAND_HALF[1]} {STAND_TOP / 2}" rgba="0.25 0.35 0.75 1" mass="0.1"/>
    </body>
    <body name="bill" pos="0 0 {STAND_TOP + BILL_HALF[2]}">
      <freejoint name="bill"/>
      <geom name="bill" type="box" size="{BILL_HALF[0]} {BILL_HALF[1]} {BILL_HALF[2]}" rgba="0.35 0.75 0.3 1"
            mass="{BILL_MASS}"/>
    </body>""",
    pairs=_pairs_xml())


def stand_edge(placement):
    """The stand's near edge (x, y) for a bill placed at `placement` (its centre's xy)."""
    return jnp.asarray(placement) - jnp.array([0.0, BILL_HALF[1] + BILL_IN])


def pad_ik(tip_yz, tilt=0.0):
    """A finger's three flexions that put its tip at (y, z) with the distal link along -y,
    flat or tilted tip-down by `tilt`."""
    l1, l2, l3 = hand.FINGER_LINKS
    phi = jnp.pi + tilt
    wrist = jnp.asarray(tip_yz) - l3 * jnp.array([jnp.cos(phi), jnp.sin(phi)])
    first, elbow = hand.two_link_ik(wrist - jnp.array([hand.FINGER_ROOT_Y, -hand.LINK_RADIUS]), l1, l2)
    flex = jnp.stack([first, elbow, phi - first - elbow])
    return jnp.clip(flex, hand.FINGER_RANGE[1:, 0], hand.FINGER_RANGE[1:, 1])


def thumb_ik(yaw, rho, z, flex3):
    """The thumb's four joint targets that put its tip `rho` in over the palm from its root
    (negative: out beyond it) at height z, in the plane the yaw turns to, with the distal
    joint at `flex3` (a planar IK in that plane)."""
    l1, l2, l3 = hand.THUMB_LINKS
    ox, oy = l2 + l3 * jnp.cos(flex3), l3 * jnp.sin(flex3)
    l23, bend = jnp.hypot(ox, oy), jnp.arctan2(oy, ox)
    first, elbow = hand.two_link_ik(jnp.stack([-rho, z + hand.LINK_RADIUS]), l1, l23)  # outward along the thumb, up
    j = jnp.stack([yaw, first, elbow - bend, jnp.asarray(flex3, jnp.float32)])
    return jnp.clip(j, hand.THUMB_RANGE[:, 0], hand.THUMB_RANGE[:, 1])


def _path(t, start, segments):
    """A piecewise-linear path after step t: from `start`, each segment (steps, point)
    moves to its point over its steps."""
    point, t0, prev = start, 0, start
    for steps, end in segments:
        s = jnp.clip((t + 1.0 - t0) / steps, 0.0, 1.0)
        point = jnp.where(t >= t0, (1 - s) * prev + s * end, point)
        t0, prev = t0 + steps, end
    return point


BILL_TOP = STAND_TOP + 2 * BILL_HALF[2]
TIP_ON = BILL_TOP + hand.LINK_RADIUS  # a fingertip's centre resting on the bill
HOVER = 0.012
# The fingers' plan, segments of (steps, kind, goal): in joint space up past the bill's far
# end (a straight path sweeps the distal links through it), the tips ("tip": y, z, distal
# joint at FLEX3_SLIDE) over the bill, down onto it and the pull, up, in joint space over the
# overhang, the distal links laid flat on it ("pad": the tip's y, z), held while the thumb
# rises, and up with it.
PAD_Z = TIP_ON + PAD_GAP
FINGER_PLAN = (
    (3, "joint", (0.6, 0.6, 0.3)),
    (4, "tip", (TOUCH, TIP_ON + HOVER)),
    (2, "tip", (TOUCH, TIP_ON - PRESS)),
    (7, "tip", (TOUCH - SLIDE, TIP_ON - PRESS)),
    (2, "tip", (TOUCH - SLIDE, TIP_ON + HOVER)),
    (4, "pad", (PAD_TIP, PAD_Z + 0.008)),
    (2, "pad", (PAD_TIP, PAD_Z)),
    (2, "pad", (PAD_TIP, PAD_Z)),
    (LIFT_STEPS, "pad", (PAD_TIP, PAD_Z + LIFT)),
)
LIFT_START = sum(s for s, _, _ in FINGER_PLAN[:-1])


def _solve(kind, goal):
    goal = jnp.asarray(goal, jnp.float32)
    return goal if kind == "joint" else hand.finger_ik(goal, FLEX3_SLIDE) if kind == "tip" else pad_ik(goal)


def finger_flex(t):
    """The index and middle fingers' flexions after step t (the same for every placement):
    Cartesian segments solve each step's point, a segment into another kind moves in joint
    space."""
    q, t0 = jnp.zeros(3), 0
    prev_kind, prev_goal, prev_q = "joint", jnp.zeros(3), jnp.zeros(3)
    for steps, kind, goal in FINGER_PLAN:
        s = jnp.clip((t + 1.0 - t0) / steps, 0.0, 1.0)
        end_q = _solve(kind, goal)
        if kind == prev_kind and kind != "joint":
            here = _solve(kind, (1 - s) * jnp.asarray(prev_goal) + s * jnp.asarray(goal, jnp.float32))
        else:
            here = (1 - s) * prev_q + s * end_q
        q = jnp.where(t >= t0, here, q)
        t0, prev_kind, prev_goal, prev_q = t0 + steps, kind, goal, end_q
    return q


THUMB_START, THUMB_CURL, THUMB_PAUSE, THUMB_UNDER, THUMB_RISE = 4, 10, 2, 3, 3


def pinch_yaw(placement):
    """The thumb's yaw that brings its tip, PINCH_RHO in from its root, under the overhang
    PINCH_IN from the stand's edge: the only part of the plan that depends on the placement."""
    y = stand_edge(placement)[1] - PINCH_IN
    return jnp.arcsin((y - hand.THUMB_ROOT[1]) / PINCH_RHO)


def thumb_plan(placement, t):
    """The thumb's four joint targets after step t: curled in joint space with its plane
    yawed out past the bill's near edge, yawed in under the overhang (a pause between, for
    the servos to catch up), up into the bill, held, and up with the fingers."""
    below = STAND_TOP - hand.LINK_RADIUS
    yaw = pinch_yaw(placement)
    under = jnp.array([PINCH_RHO, below - 0.006])
    touch = jnp.array([PINCH_RHO, below + SQUEEZE])
    top = touch + jnp.array([0.0, LIFT])
    q_out = thumb_ik(YAW_OUT, under[0], under[1], THUMB_FLEX3)
    start = THUMB_START + THUMB_CURL + THUMB_PAUSE
    segs = ((THUMB_RISE, touch), (LIFT_START - start - THUMB_UNDER - THUMB_RISE, touch), (LIFT_STEPS, top))
    rho_z = _path(t - start - THUMB_UNDER, under, segs)
    s = jnp.clip((t + 1.0 - start) / THUMB_UNDER, 0.0, 1.0)
    moving = jnp.clip((t + 1.0 - THUMB_START) / THUMB_CURL, 0.0, 1.0) * q_out
    return jnp.where(t < start, moving, thumb_ik((1 - s) * YAW_OUT + s * yaw, rho_z[0], rho_z[1], THUMB_FLEX3))


def joint_targets(placement, t):
    """All 16 servo targets after step t."""
    placement = jnp.asarray(placement, jnp.float32)
    finger = jnp.concatenate([jnp.zeros(1), finger_flex(t)])
    return jnp.concatenate([finger, finger, jnp.zeros(4), thumb_plan(placement, t)])


DEMO_PLACEMENTS = np.array([[0.008, 0.044]])
# Placements 6 mm from every evaluation placement lie within 7 mm of the demo's along y,
# where the replay lifts the bill itself; the validation sweep records its demo at the
# region's far end instead, 8 mm or more from them (its replay misses from 1 cm).
VALIDATION_DEMO_PLACEMENTS = np.array([[0.008, REGION_HIGH[1]]])
# Ten fixed evaluation placements at the region's far end along y, each at least twice the
# tolerance (1.2 cm) from the demo's, spread across x.
EVAL_PLACEMENTS = np.array([
    [0.005, 0.056], [0.008, 0.056], [0.011, 0.056], [0.005, 0.057], [0.0065, 0.057],
    [0.0095, 0.057], [0.011, 0.057], [0.005, 0.058], [0.008, 0.058], [0.011, 0.058],
])


def bill_pose(data):
    """The bill's centre [3] and rotation [3, 3] in the world (the scene's last body)."""
    return data.xpos[-1], data.xmat[-1]


def clearance(data):
    """How far the bill's lowest corner is above the stand's top (negative: below it)."""
    centre, rot = bill_pose(data)
    return centre[2] - jnp.abs(rot[2]) @ jnp.asarray(BILL_HALF) - STAND_TOP


def _to_bill(data, point):
    """A point in the bill's frame, and its distance from the bill's box."""
    centre, rot = bill_pose(data)
    local = rot.T @ (point - centre)
    return local, jnp.linalg.norm(jnp.maximum(jnp.abs(local) - jnp.asarray(BILL_HALF), 0.0))


def held(data):
    """The thumb's tip under the bill and the index's or middle's tip over it, each within
    HELD of it."""
    tips = hand.tip_positions(data)
    thumb, d_thumb = _to_bill(data, tips[3])
    index, d_index = _to_bill(data, tips[0])
    middle, d_middle = _to_bill(data, tips[1])
    finger = ((index[2] > 0) & (d_index < HELD)) | ((middle[2] > 0) & (d_middle < HELD))
    return (thumb[2] < 0) & (d_thumb < HELD) & finger


@dataclasses.dataclass(frozen=True)
class BillPick(HandTask):
    name: str = "bill_pick"
    xml: str = XML
    camera: str = "front"
    action_size: int = hand.N_JOINTS
    episode_length: int = 36
    substeps: int = 10
    guide_mask: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([0] * 12 + [1, 0, 0, 0], np.float64))
    semi_guide_mask: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([1, 1, 1, 1] + [0] * 8 + [1, 1, 1, 1], np.float64))
    placement_low: np.ndarray = dataclasses.field(default_factory=lambda: REGION_LOW.copy())
    placement_high: np.ndarray = dataclasses.field(default_factory=lambda: REGION_HIGH.copy())
    demo_placements: np.ndarray = dataclasses.field(default_factory=lambda: DEMO_PLACEMENTS.copy())
    eval_placements: np.ndarray = dataclasses.field(default_factory=lambda: EVAL_PLACEMENTS.copy())
    validation_demo_placements: np.ndarray = dataclasses.field(
        default_factory=lambda: VALIDATION_DEMO_PLACEMENTS.copy(), repr=False)
    # The region is 1.5 cm x 6 mm: no placement is 2 cm from every evaluation placement.
    validation_distance: float = 0.006
    base_policy: str = "openloop"
    seed_frames: int = 200  # the paper's on the hand
    step_size: float = hand.STEP_SIZE

    def apply_placement(self, mj_model, mjx_model, data, placement):
        qpos = data.qpos.at[_STAND_QPOS:_STAND_QPOS + 2].set(stand_edge(placement))
        return data.replace(qpos=qpos.at[_BILL_QPOS:_BILL_QPOS + 2].set(placement))

    def success(self, mjx_model, data, placement):
        return (clearance(data) >= LIFTED) & held(data)

    def expert_action(self, mjx_model, data, placement, t):
        """Steer the servo targets onto `joint_targets` for this step."""
        goal = joint_targets(placement, t.astype(jnp.float32))
        lo, hi = mjx_model.actuator_ctrlrange[:, 0], mjx_model.actuator_ctrlrange[:, 1]
        return jnp.clip((jnp.clip(goal, lo, hi) - data.ctrl) / self.step_size, -1.0, 1.0)

    def dense_reward(self, mjx_model, data, placement):
        """How far the bill's centre is from LIFT above its rest and its lowest corner from
        LIFTED above the stand, each in those units and clipped to [0, 1], averaged and
        negated (privileged): a bill tilted up at its near edge earns half."""
        centre, _ = bill_pose(data)
        rise = centre[2] - (STAND_TOP + BILL_HALF[2])
        return -0.5 * (jnp.clip(1.0 - rise / LIFT, 0.0, 1.0) + jnp.clip(1.0 - clearance(data) / LIFTED, 0.0, 1.0))

    def object_position(self, mjx_model, data, placement):
        """The bill's centre xy: it slides."""
        return bill_pose(data)[0][:2]

    def state_features(self, mjx_model, data, placement):
        """The 16 joint angles, the four fingertips (cm, from the palm's centre), the
        bill's centre (cm) and two axes (along it and its normal), and its placement (cm)."""
        centre, rot = bill_pose(data)
        tips = hand.tip_positions(data).reshape(-1)
        return jnp.concatenate([data.qpos[:hand.N_JOINTS], 100.0 * tips, 100.0 * centre, rot[:, 1], rot[:, 2],
                                100.0 * jnp.asarray(placement)])
