"""Relational keypoint features for the OT reward and the actor; keypoint roles without labels.

The OT reward compares a rollout's frames with a demo's.  Features that locate things
in the image make a rollout whose cup stands elsewhere than the demo's look unlike the
demo even when it does the right thing (the peg is over *its* cup); what a rollout
should match is the robot's position relative to the object it acts on.

With the keypoint encoder (z = K keypoints' x then y, fish_jax.encoder), two kinds of
frames say which keypoint is which, from one demonstration or several:
- the demos' frames: a keypoint that moves along a demo tracks the robot (its motion
  score is its temporal spread within a demo, averaged over demos);
- first frames at several placements (the demos' own and those of other episodes, e.g.
  the first online round's, before any action): the robot stands at its home pose, so
  what differs between them is the placed object.  The object's keypoints are the ones
  displaced *together*: the largest group of keypoints whose displacements across the
  first frames agree (a keypoint that jumps between places on its own is no object).
Robot weight = max(motion - placement, 0), with placement the keypoint's RMS displacement
across the first frames; object weight = max(1 - mismatch / object_tolerance, 0), with
mismatch the keypoint's mean squared difference from the group's mean displacement,
relative to that displacement's mean square.  Each is normalised to sum to 1.

When the first frames' object locations are known from their pixels
(`fish_jax.object_location`, with BC's object term having put a keypoint on the object),
the object weights come from those instead: a keypoint's weight is exp(-d^2 / 2 sigma^2),
d its RMS distance from the object over the first frames and sigma one input pixel.  A
keypoint that moves with the object's displacement but off its centre (part of a group
above, drawn to the robot later in the episode) sits pixels away and gets none.

`relational_features` (for the OT reward) are the robot keypoints' offsets from the
object keypoints' weighted centroid, each scaled by the square root of its robot weight,
so the squared Euclidean distance between two frames' features is the robot-weighted
mean squared difference of those offsets.  `robot_offsets` are the same offsets
unweighted (for the actor and critic, divided by `robot_offsets_scale`: unit RMS over
the demo frames).  Neither changes when the whole scene moves in the image.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["KeypointRoles", "keypoint_roles", "relational_features", "robot_offsets", "robot_offsets_scale",
           "robot_offsets_spread"]

# Keypoints displaced by less than this fraction of the largest RMS displacement across the
# first frames do not vote for the object's group (the robot at home, the background).
_MOVERS = 0.25


class KeypointRoles(NamedTuple):
    robot: jax.Array  # [K], sums to 1
    object: jax.Array  # [K], sums to 1


def _keypoints(z):
    """z [..., 2K] (all x, then all y) -> [..., K, 2]."""
    k = z.shape[-1] // 2
    return jnp.stack([z[..., :k], z[..., k:]], -1)


def _flat(kp):
    """[..., K, 2] -> [..., 2K] in the encoder's layout (all x, then all y)."""
    return jnp.concatenate([kp[..., 0], kp[..., 1]], -1)


def keypoint_roles(demo_feats: jax.Array, first_feats: jax.Array | None = None,
                   object_tolerance: float = 0.1, object_at: jax.Array | None = None,
                   object_sigma: float | None = None) -> KeypointRoles:
    """Robot and object weights per keypoint (module doc) from demo features [N, T, 2K] and
    first-frame features [E, 2K] of episodes at other placements (None: the demos' own first
    frames only); the demos' and the episodes' first frames together must number >= 2.
    `object_at` [N + E, 2]: the object's location in keypoint coordinates at those first
    frames (the demos' first), with `object_sigma` (one pixel in keypoint units): the
    object weights from it (module doc)."""
    if demo_feats.ndim != 3 or demo_feats.shape[-1] % 2:
        raise ValueError(f"keypoint_roles needs demo features [N, T, 2K], got {demo_feats.shape}")
    firsts = demo_feats[:, 0]
    if first_feats is not None:
        if first_feats.ndim != 2 or first_feats.shape[-1] != demo_feats.shape[-1]:
            raise ValueError(f"first_feats must be [E, {demo_feats.shape[-1]}], got {first_feats.shape}")
        firsts = jnp.concatenate([firsts, first_feats])
    if firsts.shape[0] < 2:
        raise ValueError("keypoint_roles needs first frames at >= 2 placements (the demos' and first_feats), "
                         f"got {firsts.shape[0]}")
    kp = _keypoints(demo_feats)  # [N, T, K, 2]
    motion = jnp.linalg.norm(kp.std(1), axis=-1).mean(0)
    disp = _keypoints(firsts)
    disp = disp - disp.mean(0)  # [M, K, 2]
    power = (disp ** 2).sum(-1).mean(0)  # [K] mean squared displacement
    placement = jnp.sqrt(power)
    robot = jnp.maximum(motion - placement, 0.0)
    robot = robot / jnp.maximum(robot.sum(), 1e-8)
    if object_at is not None:
        obj = _sitting_on(_keypoints(firsts), object_at, object_sigma)
    else:
        obj = _displaced_group(kp, disp, power, placement, firsts.shape[0], object_tolerance)
    return KeypointRoles(robot, obj / obj.sum())


def _displaced_group(kp, disp, power, placement, m, object_tolerance):
    """Object weights [K] from the keypoints displaced together across the M first frames
    (module doc), from demo keypoints [N, T, K, 2] and first-frame displacements [M, K, 2]
    with their mean square `power` and its root `placement` [K]."""
    # the object: a group of movers whose displacements agree with one another; every mover
    # anchors a candidate group, and the one whose members follow it most closely wins
    pair = ((disp[:, :, None] - disp[:, None, :]) ** 2).sum(-1).mean(0)  # [K, K]
    mover = placement >= _MOVERS * placement.max()
    agree = (pair <= object_tolerance * jnp.maximum(power[:, None], power[None, :])) & mover[:, None] & mover[None, :]
    groups = agree.astype(jnp.float32)  # [A, K]: row a, the group anchored at keypoint a
    common = jnp.einsum("mkd,ak->amd", disp, groups) / jnp.maximum(groups.sum(1), 1.0)[:, None, None]
    first_miss = ((disp[None] - common[:, :, None]) ** 2).sum(-1).mean(1)  # [A, K]
    # Several demos add evidence: the object's keypoints stay displaced across the demos as
    # the group is at the first frame, at every frame (one drawn to the robot later is not).
    n, t = kp.shape[:2]
    across = kp - kp.mean(0)  # [N, T, K, 2]
    demo_common = common[:, :n] - common[:, :n].mean(1, keepdims=True)  # [A, N, 2]
    demo_miss = ((across[None] - demo_common[:, :, None, None]) ** 2).sum(-1).mean((1, 2))  # [A, K]
    # weights: the degrees of freedom each kind of frame carries (none: one demo)
    miss = ((m - 1) * first_miss + (n - 1) * t * demo_miss) / ((m - 1) + (n - 1) * t)
    mismatch = miss / jnp.maximum((common ** 2).sum(-1).mean(1), 1e-8)[:, None]  # [A, K]
    weights = jnp.maximum(1.0 - mismatch / object_tolerance, 0.0)
    support = jnp.where(mover, (weights * power[None, :]).sum(1), -1.0)
    anchor = jnp.argmax(support)
    obj, mismatch = weights[anchor], mismatch[anchor]
    return jnp.where(obj.sum() > 0, obj, jax.nn.one_hot(jnp.argmin(mismatch), obj.shape[0]))


def _sitting_on(kp, object_at, sigma):
    """Object weights [K] from first-frame keypoints [M, K, 2] and the object's location [M, 2]:
    exp(-d^2 / 2 sigma^2) with d each keypoint's RMS distance from it (the nearest keypoint's
    weight is 1 however far it is, so the weights never all vanish)."""
    if object_at.shape != (kp.shape[0], 2) or sigma is None:
        raise ValueError(f"object_at must be [{kp.shape[0]}, 2] (one location per first frame) with object_sigma, "
                         f"got {tuple(object_at.shape)}, sigma {sigma}")
    d2 = ((kp - object_at[:, None]) ** 2).sum(-1).mean(0)
    return jnp.exp(-(d2 - d2.min()) / (2 * sigma ** 2))


def _object_offsets(z, roles):
    """z [..., 2K] -> [..., K, 2]: each keypoint's offset from the object keypoints' weighted centroid."""
    kp = _keypoints(z)
    return kp - jnp.einsum("...kd,k->...d", kp, roles.object)[..., None, :]


def relational_features(z: jax.Array, roles: KeypointRoles) -> jax.Array:
    """z [..., 2K] -> [..., 2K]: sqrt(robot weight) x (keypoint - object centroid), flattened."""
    return _flat(_object_offsets(z, roles) * jnp.sqrt(roles.robot)[:, None])


def robot_offsets(z: jax.Array, roles: KeypointRoles) -> jax.Array:
    """z [..., 2K] -> [..., 2K]: each robot keypoint's offset from the object centroid,
    unweighted (an input for the actor and critic); zero for keypoints whose robot weight
    is under a tenth of the uniform 1/K."""
    robot = roles.robot > 0.1 / roles.robot.shape[0]
    return _flat(_object_offsets(z, roles) * robot[:, None])


def robot_offsets_scale(demo_feats: jax.Array, roles: KeypointRoles) -> jax.Array:
    """The RMS per robot coordinate of `robot_offsets` over the demo frames [N, T, 2K]:
    dividing by it gives the actor unit-scale inputs (raw offsets are ~0.03 per cm on
    peg-in-cup)."""
    demo = robot_offsets(demo_feats, roles)
    n_robot = jnp.maximum(jnp.sum(jnp.any(demo != 0, axis=(0, 1))), 1)
    return jnp.maximum(jnp.sqrt(jnp.sum(demo ** 2) / (demo[..., 0].size * n_robot)), 1e-8)


def robot_offsets_spread(first_feats: jax.Array, roles: KeypointRoles) -> jax.Array:
    """The RMS per robot coordinate of `robot_offsets` about their mean over first frames at
    several placements [K, 2K]: how far the placement alone moves them (the robot is at home
    in every first frame).  Against `robot_offsets_scale` it tells a task whose placements
    span the demo's motion (peg-in-cup) from one whose placements vary by a sliver of it
    (key insertion: millimetres against a 2.4 cm descent)."""
    offsets = robot_offsets(first_feats, roles)
    n_robot = jnp.maximum(jnp.sum(jnp.any(offsets != 0, axis=0)), 1)
    spread = offsets - offsets.mean(0)
    return jnp.maximum(jnp.sqrt(jnp.sum(spread ** 2) / (offsets.shape[0] * n_robot)), 1e-8)
