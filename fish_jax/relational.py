"""Relational keypoint features for the OT reward and the actor; keypoint roles from the demos.

The OT reward compares a rollout's frames with a demo's.  Features that locate things
in the image make a rollout whose cup stands elsewhere than the demo's look unlike the
demo even when it does the right thing (the peg is over *its* cup); what a rollout
should match is the robot's position relative to the object it acts on.

With the keypoint encoder (z = K keypoints' x then y, fish_jax.encoder), the demos say
which keypoint is which, without labels:
- a keypoint that moves along a demo tracks the robot: its motion score is its
  temporal spread within a demo, averaged over demos;
- the placed object is where the demos end (the robot acts on it), so a keypoint that
  tracks it is displaced across demos as the robot's final position is, at every frame
  (the object stands still): its mismatch is the mean squared difference between its
  across-demo displacements and those of the robot keypoints' final centroid, relative
  to the latter's variance.  (A keypoint that merely differs between the demos' first
  frames is not enough: on peg-in-cup several channels jump between demos without
  tracking the cup; session 7.)
Robot weight = max(motion - placement, 0), with placement the keypoint's spread across
the demos' first frames, where the robot stands at the same home pose; object weight =
max(1 - mismatch / object_tolerance, 0) (the best-matching keypoint alone if none is
within the tolerance); each normalised to sum to 1.

`relational_features` (for the OT reward) are the robot keypoints' offsets from the
object keypoints' weighted centroid, each scaled by the square root of its robot weight,
so the squared Euclidean distance between two frames' features is the robot-weighted
mean squared difference of those offsets.  `robot_offsets` are the same offsets
unweighted (for the actor and critic, divided by `robot_offsets_scale`: unit RMS over
the demo frames).  Neither changes when the whole scene moves in the image.  Needs at
least two demos with different placements.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["KeypointRoles", "keypoint_roles", "relational_features", "robot_offsets", "robot_offsets_scale"]


class KeypointRoles(NamedTuple):
    robot: jax.Array  # [K], sums to 1
    object: jax.Array  # [K], sums to 1 within each view
    # [K] int, the camera view (0 .. views-1, left to right) each keypoint lies in; None: one view
    view: jax.Array | None = None


def _keypoints(z):
    """z [..., 2K] (all x, then all y) -> [..., K, 2]."""
    k = z.shape[-1] // 2
    return jnp.stack([z[..., :k], z[..., k:]], -1)


def _flat(kp):
    """[..., K, 2] -> [..., 2K] in the encoder's layout (all x, then all y)."""
    return jnp.concatenate([kp[..., 0], kp[..., 1]], -1)


def keypoint_roles(demo_feats: jax.Array, object_tolerance: float = 0.1, views: int = 1) -> KeypointRoles:
    """Robot and object weights per keypoint from demo features [N >= 2, T, 2K] (module doc);
    `object_tolerance` is the largest mismatch (relative) that still counts as the object;
    `views`: camera views side by side in the image (static)."""
    if demo_feats.ndim != 3 or demo_feats.shape[0] < 2 or demo_feats.shape[-1] % 2:
        raise ValueError(f"keypoint_roles needs [N >= 2 demos, T, 2K] features, got {demo_feats.shape}")
    if not (isinstance(views, int) and views >= 1):
        raise ValueError(f"views must be a positive int, got {views!r}")
    kp = _keypoints(demo_feats)  # [N, T, K, 2]
    motion = jnp.linalg.norm(kp.std(1), axis=-1).mean(0)
    placement = jnp.linalg.norm(kp[:, 0].std(0), axis=-1)
    robot = jnp.maximum(motion - placement, 0.0)
    robot = robot / jnp.maximum(robot.sum(), 1e-8)
    displaced = kp - kp.mean(0)
    if views == 1:
        goal = jnp.einsum("nkd,k->nd", kp[:, -1], robot)
        goal = goal - goal.mean(0)
        mismatch = ((displaced - goal[:, None, None]) ** 2).sum(-1).mean((0, 1)) / jnp.maximum(
            (goal ** 2).sum(-1).mean(), 1e-8)
        obj = jnp.maximum(1.0 - mismatch / object_tolerance, 0.0)
        obj = jnp.where(obj.sum() > 0, obj, jax.nn.one_hot(jnp.argmin(mismatch), obj.shape[0]))
        return KeypointRoles(robot, obj / obj.sum(), None)
    # x in [-1, 1] spans the whole image; view v covers [-1 + 2v/views, -1 + 2(v+1)/views)
    view = jnp.clip(jnp.floor((kp[..., 0].mean((0, 1)) + 1.0) * views / 2.0), 0, views - 1).astype(jnp.int32)
    same = (view[:, None] == view[None, :]).astype(jnp.float32)
    in_view = same * robot[None, :]  # row k: the robot weights of k's view
    in_view = in_view / jnp.maximum(in_view.sum(1, keepdims=True), 1e-8)
    goal = jnp.einsum("njd,kj->nkd", kp[:, -1], in_view)  # [N, K, 2]: k's view's robot centroid
    goal = goal - goal.mean(0)
    mismatch = ((displaced - goal[:, None]) ** 2).sum(-1).mean((0, 1)) / jnp.maximum(
        (goal ** 2).sum(-1).mean(0), 1e-8)
    obj = jnp.maximum(1.0 - mismatch / object_tolerance, 0.0)
    # per view: the keypoints within tolerance, else that view's best match alone
    best = mismatch <= jnp.where(same > 0, mismatch[None, :], jnp.inf).min(1)
    obj = jnp.where(same @ obj > 0, obj, best.astype(jnp.float32))
    return KeypointRoles(robot, obj / jnp.maximum(same @ obj, 1e-8), view)


def _object_offsets(z, roles, object_z=None):
    """z [..., 2K] -> [..., K, 2]: each keypoint's offset from the object keypoints' weighted
    centroid, read off `object_z` (broadcast against z) when given, else off z itself."""
    kp = _keypoints(z)
    ref = kp if object_z is None else _keypoints(object_z)
    if roles.view is None:
        return kp - jnp.einsum("...kd,k->...d", ref, roles.object)[..., None, :]
    same = (roles.view[:, None] == roles.view[None, :]).astype(jnp.float32)  # [K, K]
    return kp - jnp.einsum("...jd,kj->...kd", ref, same * roles.object[None, :])


def relational_features(z: jax.Array, roles: KeypointRoles, object_z: jax.Array | None = None) -> jax.Array:
    """z [..., 2K] -> [..., 2K]: sqrt(robot weight) x (keypoint - object centroid), flattened;
    the centroid from `object_z` when given (e.g. an episode's first frame, z[..., :1, :])."""
    return _flat(_object_offsets(z, roles, object_z) * jnp.sqrt(roles.robot)[:, None])


def robot_offsets(z: jax.Array, roles: KeypointRoles, object_z: jax.Array | None = None) -> jax.Array:
    """z [..., 2K] -> [..., 2K]: each robot keypoint's offset from the object centroid (from
    `object_z` when given), unweighted (an input for the actor and critic); zero for
    keypoints whose robot weight is under a tenth of the uniform 1/K."""
    robot = roles.robot > 0.1 / roles.robot.shape[0]
    return _flat(_object_offsets(z, roles, object_z) * robot[:, None])


def robot_offsets_scale(demo_feats: jax.Array, roles: KeypointRoles, object_z: jax.Array | None = None) -> jax.Array:
    """The RMS per robot coordinate of `robot_offsets` over the demo frames [N, T, 2K]:
    dividing by it gives the actor unit-scale inputs (raw offsets are ~0.03 per cm on
    peg-in-cup)."""
    demo = robot_offsets(demo_feats, roles, object_z)
    n_robot = jnp.maximum(jnp.sum(jnp.any(demo != 0, axis=(0, 1))), 1)
    return jnp.maximum(jnp.sqrt(jnp.sum(demo ** 2) / (demo[..., 0].size * n_robot)), 1e-8)
