"""Cube flip (Allegro-like hand): the fingers curl over a cube on the palm and tip it over
by 90 degrees towards the wrist.

The hand of `envs.tasks.hand` faces up; a 3 cm cube whose six faces have distinct
colours rests on the palm, placed per episode within 2 x 5 cm (x across the fingers, y
along them).  The index, middle and ring fingers curl up and back over the palm, bring
their tips down behind the cube's far face and push it towards the wrist at 9/10 of its
height: it tips about its near bottom edge and falls onto its near face.  The push must
start just behind the cube and end past the tipping point.  A replay of the demo flips
cubes within about 1 cm of the demo's along y (`TOLERANCE`): a cube further from the
fingers is pushed too little and falls back; a nearer one is struck on its top.  Both are
fixed by the two proximal flexions of the three fingers, the guided subspace.

Action: delta joint targets in [-1, 1]^16, 0.2 rad per unit per step (`envs.tasks.hand`).
35 steps.  Guided offsets: flex 1 and 2 of the index, middle and ring fingers.
Semi-guided: all their joints (abduction and the three flexions).
Success (final step): the cube's original top face points at the wrist (its up axis
within 25 degrees of -y), resting on the palm.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from envs.tasks import hand
from envs.tasks.hand import HandTask

HALF = 0.015  # the cube's half side
REST_HEIGHT = HALF  # its centre above the palm, resting
FRICTION_PALM = 1.0  # cube on palm; on the fingers 0.4, so a tip slides over its face
FRICTION_FINGER = 0.4
FLIPPED_COS = float(np.cos(np.radians(25.0)))  # the up axis within 25 degrees of -y
RESTING_HEIGHT = HALF + 0.004
REGION_LOW = np.array([-0.01, -0.0175])
REGION_HIGH = np.array([0.01, 0.0325])
# The replay of the demo flips cubes within about 1 cm of its placement along y (at x = 0:
# -0.75 to +1 cm; 1 cm off along x: -0.25 to +1 cm); the eval placements keep twice this.
TOLERANCE = 0.01
# The expert's plan for the fingertips, in the fingers' plane (y, z): down behind the cube's
# far face (`BEHIND` beyond it), a push at `PUSH_HEIGHT` to `PUSH_END` past the cube's centre
# (beyond the tipping point), then up and back.  The distal joint is held at FLEX3.
BEHIND = 0.004
PUSH_HEIGHT = 0.027
PUSH_END = -0.008
FLEX3 = 1.4
APPROACH_STEPS, PUSH_STEPS = 12, 18
_CUBE_QPOS = hand.N_JOINTS  # the cube's free joint follows the hand's 16

_FACES = (  # name, centre, half-extents, colour
    ("top", (0, 0, HALF), (0.012, 0.012, 0.0004), "0.95 0.95 0.95 1"),
    ("bottom", (0, 0, -HALF), (0.012, 0.012, 0.0004), "0.6 0.2 0.7 1"),
    ("far", (0, HALF, 0), (0.012, 0.0004, 0.012), "0.15 0.3 0.85 1"),
    ("near", (0, -HALF, 0), (0.012, 0.0004, 0.012), "0.95 0.8 0.1 1"),
    ("right", (HALF, 0, 0), (0.0004, 0.012, 0.012), "0.85 0.15 0.15 1"),
    ("left", (-HALF, 0, 0), (0.0004, 0.012, 0.012), "0.15 0.7 0.2 1"),
)


def _faces_xml() -> str:
    return "\n      ".join(f'<geom name="face_{n}" type="box" size="{s[0]} {s[1]} {s[2]}" '
                           f'pos="{p[0]} {p[1]} {p[2]}" rgba="{c}" mass="0"/>' for n, p, s, c in _FACES)


def _pairs_xml() -> str:
    f, g = FRICTION_PALM, FRICTION_FINGER
    pairs = [f'<pair geom1="cube" geom2="palm" friction="{f} {f} 0.005 0.0001 0.0001"/>']
    pairs += [f'<pair geom1="cube" geom2="{link}" friction="{g} {g} 0.005 0.0001 0.0001"/>'
              for link in hand.link_names() if link != "thumb_proximal"]
    return "\n    ".join(pairs)


XML = hand.scene_xml(
    "cube_flip",
    camera='<camera name="front" pos="0 -0.17 0.2" xyaxes="1 0 0 0 0.8 0.6" fovy="40"/>',
    bodies=f"""
    <body name="cube" pos="0 0 {REST_HEIGHT}">
      <freejoint name="cube"/>
      <geom name="cube" type="box" size="{HALF} {HALF} {HALF}" rgba="0.3 0.3 0.3 1" mass="0.03"/>
      {_faces_xml()}
    </body>""",
    pairs=_pairs_xml())

DEMO_PLACEMENTS = np.array([[0.0, 0.0075]])
# Placements 2 cm from every evaluation placement lie in a band around the demo's y, where
# the replay flips the cube itself; the validation sweep records its demo at the region's
# near end instead, 2.4 to 2.6 cm from them (the evaluation placements from the demo's: 2.0 to 2.5).
VALIDATION_DEMO_PLACEMENTS = np.array([[0.0, REGION_LOW[1]]])
# Ten fixed evaluation placements at the region's two ends along y, each at least twice the
# tolerance (2 cm) from the demo's, spread across x (the band between is the replay's own).
EVAL_PLACEMENTS = np.array([
    [-0.01, -0.0175], [0.0, -0.0175], [0.01, -0.0175], [-0.005, -0.0135], [0.005, -0.0135],
    [-0.01, 0.0325], [0.0, 0.0325], [0.01, 0.0325], [-0.005, 0.0285], [0.005, 0.0285],
])


def cube_pose(data):
    """The cube's centre [3] and its up axis (the body's z axis) [3] in the world."""
    return data.xpos[-1], data.xmat[-1][:, 2]


def finger_targets(placement, t):
    """The expert's flexion targets [3] (each of index, middle and ring) after step t."""
    far_face = placement[1] + HALF + hand.LINK_RADIUS + BEHIND
    start = jnp.array([far_face, PUSH_HEIGHT])
    end = jnp.array([placement[1] + PUSH_END, PUSH_HEIGHT + 0.002])
    up = jnp.array([placement[1] + HALF, 0.065])
    approach = (t + 1.0) / APPROACH_STEPS
    push = jnp.clip((t + 1.0 - APPROACH_STEPS) / PUSH_STEPS, 0.0, 1.0)
    lift = jnp.clip((t + 1.0 - APPROACH_STEPS - PUSH_STEPS) / 5.0, 0.0, 1.0)
    pushing = hand.finger_ik((1 - push) * start + push * end, FLEX3)
    lifting = hand.finger_ik((1 - lift) * end + lift * up, FLEX3)
    return jnp.where(t < APPROACH_STEPS, approach * hand.finger_ik(start, FLEX3),
                     jnp.where(t < APPROACH_STEPS + PUSH_STEPS, pushing, lifting))


def joint_targets(placement, t):
    """All 16 servo targets after step t: the three fingers' flexions, the rest at home."""
    flex = finger_targets(jnp.asarray(placement), t)
    finger = jnp.concatenate([jnp.zeros(1), flex])
    return jnp.concatenate([finger, finger, finger, jnp.zeros(4)])


@dataclasses.dataclass(frozen=True)
class CubeFlip(HandTask):
    name: str = "cube_flip"
    xml: str = XML
    camera: str = "front"
    action_size: int = hand.N_JOINTS
    episode_length: int = 35
    substeps: int = 10
    guide_mask: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([0, 1, 1, 0] * 3 + [0] * 4, np.float64))
    semi_guide_mask: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([1, 1, 1, 1] * 3 + [0] * 4, np.float64))
    placement_low: np.ndarray = dataclasses.field(default_factory=lambda: REGION_LOW.copy())
    placement_high: np.ndarray = dataclasses.field(default_factory=lambda: REGION_HIGH.copy())
    demo_placements: np.ndarray = dataclasses.field(default_factory=lambda: DEMO_PLACEMENTS.copy())
    eval_placements: np.ndarray = dataclasses.field(default_factory=lambda: EVAL_PLACEMENTS.copy())
    validation_demo_placements: np.ndarray = dataclasses.field(
        default_factory=lambda: VALIDATION_DEMO_PLACEMENTS.copy(), repr=False)
    base_policy: str = "openloop"
    seed_frames: int = 200  # the paper's on the hand
    step_size: float = hand.STEP_SIZE
    tip_actions: bool = False  # True: the fingers' tips in (y, z), `tip_step` metres a unit (hand.HandTask)
    tip_step: float = 0.02

    def apply_placement(self, mj_model, mjx_model, data, placement):
        return data.replace(qpos=data.qpos.at[_CUBE_QPOS:_CUBE_QPOS + 2].set(placement))

    def success(self, mjx_model, data, placement):
        centre, up = cube_pose(data)
        on_palm = (jnp.abs(centre[0]) < hand.PALM_HALF[0]) & \
            (jnp.abs(centre[1] - hand.PALM_CENTRE_Y) < hand.PALM_HALF[1])
        return (-up[1] > FLIPPED_COS) & on_palm & (centre[2] < RESTING_HEIGHT)

    def expert_action(self, mjx_model, data, placement, t):
        """Steer the servo targets onto `joint_targets` for this step."""
        return self.joints_to_action(mjx_model, data, joint_targets(placement, t.astype(jnp.float32)))

    def dense_reward(self, mjx_model, data, placement):
        """How far the up axis is from -y, (1 + up_y) / 2 in [0, 1], plus the centre's
        height above resting in units of 1 cm, negated (privileged)."""
        centre, up = cube_pose(data)
        return -(0.5 * (1.0 + up[1]) + jnp.maximum(centre[2] - REST_HEIGHT, 0.0) / 0.01)

    def object_position(self, mjx_model, data, placement):
        """The cube's centre xy: it moves as it tips."""
        return cube_pose(data)[0][:2]

    def state_features(self, mjx_model, data, placement):
        """The 16 joint angles, the four fingertips (cm, from the palm's centre), the
        cube's centre (cm) and up axis, and its placement (cm)."""
        centre, up = cube_pose(data)
        tips = hand.tip_positions(data).reshape(-1)
        return jnp.concatenate([data.qpos[:hand.N_JOINTS], 100.0 * tips, 100.0 * centre, up,
                                100.0 * jnp.asarray(placement)])
