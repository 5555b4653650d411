"""Keypoint roles from demos and the relational OT features built on them."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax.relational import keypoint_roles, relational_features, robot_offsets, robot_offsets_scale


def _z(kp):
    """[..., K, 2] keypoints -> the encoder's layout [..., 2K] (all x, then all y)."""
    return jnp.concatenate([kp[..., 0], kp[..., 1]], -1)


def _demos(n=3, t=21, distractor=False):
    """Keypoints 0-1 on the robot (same home pose, moving to the object), 2-3 on the object
    (placed per demo, still), 4-5 on the background (never move); with `distractor`, a 7th
    that stands still at a different place in each demo, unrelated to the object's."""
    rng = np.random.default_rng(0)
    obj = rng.uniform(-0.5, 0.5, (n, 2))
    home = np.array([[0.0, -0.8], [0.1, -0.8]])
    frac = np.linspace(0, 1, t)[None, :, None, None]
    robot = home[None, None] + frac * (obj[:, None, None] - home[None, None])
    objk = obj[:, None, None] + np.array([[0.0, 0.0], [0.05, 0.0]])[None, None]
    objk = np.broadcast_to(objk, (n, t, 2, 2))
    bg = np.broadcast_to(np.array([[0.9, 0.9], [-0.9, 0.9]]), (n, t, 2, 2))
    parts = [robot, objk, bg]
    if distractor:
        parts.append(np.broadcast_to(rng.uniform(-0.5, 0.5, (n, 1, 1, 2)), (n, t, 1, 2)))
    return jnp.asarray(np.concatenate(parts, 2), jnp.float32)  # [n, t, 6 or 7, 2]


def test_roles_from_demos():
    roles = keypoint_roles(_z(_demos()))
    robot, obj = np.asarray(roles.robot), np.asarray(roles.object)
    np.testing.assert_allclose(robot.sum(), 1.0, atol=1e-6)
    np.testing.assert_allclose(obj.sum(), 1.0, atol=1e-6)
    assert robot[:2].min() > 0.3 and robot[2:].max() < 1e-5
    assert obj[2:4].min() > 0.3 and obj[[0, 1, 4, 5]].max() < 1e-5
    # A keypoint that differs between the demos' first frames but not as the robot's end
    # point does (spread across first frames was session 6's object score) is no object.
    roles = keypoint_roles(_z(_demos(distractor=True)))
    obj = np.asarray(roles.object)
    assert obj[6] < 1e-5 and obj[2:4].min() > 0.3
    with pytest.raises(ValueError, match="N >= 2"):
        keypoint_roles(_z(_demos())[:1])


def test_features_see_the_relation_not_the_place():
    kp = _demos()
    roles = keypoint_roles(_z(kp))
    f = jax.jit(relational_features)
    frame = kp[0, 10]
    moved_scene = frame + jnp.array([0.2, -0.1])  # everything shifts in the image
    np.testing.assert_allclose(np.asarray(f(_z(moved_scene), roles)), np.asarray(f(_z(frame), roles)), atol=1e-6)
    robot_off = frame.at[:2].add(jnp.array([0.1, 0.0]))  # the robot misses the object by 0.1
    diff = f(_z(robot_off), roles) - f(_z(frame), roles)
    np.testing.assert_allclose(float(jnp.linalg.norm(diff)), 0.1, rtol=1e-4)  # sqrt(sum of robot weights) = 1
    batched = jax.vmap(lambda z: relational_features(z, roles))(_z(kp).reshape(-1, 12))
    assert batched.shape == (kp.shape[0] * kp.shape[1], 12)
    g = jax.grad(lambda z: relational_features(z, roles).sum())(_z(frame))
    assert bool(jnp.isfinite(g).all())


def test_robot_offsets_are_the_robot_keypoints_relative_to_the_object():
    kp = _demos()
    roles = keypoint_roles(_z(kp))
    frame = kp[1, 7]
    off = np.asarray(jax.jit(robot_offsets)(_z(frame), roles))
    expected = np.asarray(frame[:2] - frame[2:4].mean(0))  # robot keypoints 0-1, object 2-3 weighted equally
    np.testing.assert_allclose(off[[0, 1]], expected[:, 0], atol=1e-5)
    np.testing.assert_allclose(off[[6, 7]], expected[:, 1], atol=1e-5)
    np.testing.assert_allclose(off[[2, 3, 4, 5, 8, 9, 10, 11]], 0.0, atol=1e-7)  # not robot keypoints
    moved = np.asarray(robot_offsets(_z(frame + jnp.array([0.3, 0.2])), roles))
    np.testing.assert_allclose(moved, off, atol=1e-6)


def test_robot_offsets_scale_gives_unit_rms_on_the_demo_frames():
    z = _z(_demos())
    roles = keypoint_roles(z)
    demo = np.asarray(robot_offsets(z, roles) / jax.jit(robot_offsets_scale)(z, roles))  # [N, T, 12]
    np.testing.assert_allclose(np.sqrt(np.mean(demo[..., [0, 1, 6, 7]] ** 2)), 1.0, rtol=1e-5)  # robot coords
    raw = np.asarray(robot_offsets(z, roles))
    np.testing.assert_allclose(demo * np.sqrt(np.mean(raw[..., [0, 1, 6, 7]] ** 2)), raw, atol=1e-5)


def test_object_read_at_the_first_frame_ignores_later_drift_of_the_object_keypoints():
    """Late in an episode the object's keypoints can be pulled towards the robot covering
    the object; with the centroid from the episode's first frame the features do not move."""
    kp = _demos()
    roles = keypoint_roles(_z(kp))
    episode = kp[0]  # [T, K, 2]
    drifted = episode.at[12:, 2:4].add(jnp.array([0.05, 0.03]))  # object keypoints drift late
    first = lambda e: relational_features(_z(e), roles, _z(e)[..., :1, :])
    np.testing.assert_allclose(np.asarray(first(drifted)), np.asarray(first(episode)), atol=1e-6)
    each = relational_features(_z(drifted), roles) - relational_features(_z(episode), roles)
    assert float(jnp.abs(each[12:]).max()) > 0.02 and float(jnp.abs(each[:12]).max()) < 1e-6
    # The object standing still, first-frame and per-frame centroids agree.
    np.testing.assert_allclose(np.asarray(first(episode)), np.asarray(relational_features(_z(episode), roles)),
                               atol=1e-6)
    off = robot_offsets(_z(drifted), roles, _z(drifted)[:1])
    np.testing.assert_allclose(np.asarray(off), np.asarray(robot_offsets(_z(episode), roles)), atol=1e-6)
    scale = robot_offsets_scale(_z(kp), roles, _z(kp)[:, :1])
    np.testing.assert_allclose(float(scale), float(robot_offsets_scale(_z(kp), roles)), rtol=1e-6)


def _two_view_demos(n=3, t=21):
    """The scene of `_demos` seen by two cameras side by side: view 0 (x < 0) holds robot
    keypoint 0 and object keypoint 1, view 1 (x >= 0) robot keypoint 2, object keypoint 3
    and a background keypoint 4.  The object's place maps differently into each view, as
    a second camera's would."""
    rng = np.random.default_rng(1)
    obj = rng.uniform(-1, 1, (n, 2))
    frac = np.linspace(0, 1, t)[None, :, None]
    cup0 = np.stack([-0.5 + 0.2 * obj[:, 0], 0.3 * obj[:, 1]], -1)[:, None]  # [n, 1, 2]
    cup1 = np.stack([0.5 + 0.2 * obj[:, 1], 0.2 * obj[:, 0]], -1)[:, None]
    home0, home1 = np.array([-0.5, -0.8]), np.array([0.5, -0.8])
    kp = np.stack([np.broadcast_to(home0 + frac * (cup0 - home0), (n, t, 2)), np.broadcast_to(cup0, (n, t, 2)),
                   np.broadcast_to(home1 + frac * (cup1 - home1), (n, t, 2)), np.broadcast_to(cup1, (n, t, 2)),
                   np.broadcast_to(np.array([0.8, 0.8]), (n, t, 2))], 2)
    return jnp.asarray(kp, jnp.float32)


def test_two_views_pair_each_keypoint_with_its_own_views_object():
    kp = _two_view_demos()
    roles = keypoint_roles(_z(kp), views=2)
    np.testing.assert_array_equal(np.asarray(roles.view), [0, 0, 1, 1, 1])
    np.testing.assert_allclose(np.asarray(roles.object), [0, 1, 0, 1, 0], atol=1e-6)  # sums to 1 per view
    assert np.asarray(roles.robot)[[0, 2]].min() > 0.3 and np.asarray(roles.robot)[[1, 3, 4]].max() < 1e-6
    off = np.asarray(robot_offsets(_z(kp), roles)).reshape(kp.shape[:2] + (2, 5)).transpose(0, 1, 3, 2)
    np.testing.assert_allclose(off[:, -1], 0.0, atol=1e-6)  # each robot keypoint ends on its view's object
    np.testing.assert_allclose(off[:, 0, 2], np.asarray(np.array([0.5, -0.8]) - kp[:, 0, 3]), atol=1e-6)
    # one view (the default) makes no view assignment
    single = keypoint_roles(_z(kp))
    assert single.view is None
    with pytest.raises(ValueError, match="views"):
        keypoint_roles(_z(kp), views=0)
