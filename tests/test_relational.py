"""Keypoint roles from demos and the relational OT features built on them."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax.relational import keypoint_roles, relational_features, robot_offsets, robot_offsets_scale, robot_offsets_spread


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


def _firsts(n=12, distractor=False, seed=1):
    """First frames [n, K, 2] at n other placements, matching `_demos`' scene: robot at home,
    object keypoints displaced together, background still (the distractor on its own)."""
    rng = np.random.default_rng(seed)
    obj = rng.uniform(-0.5, 0.5, (n, 1, 2))
    home = np.broadcast_to(np.array([[0.0, -0.8], [0.1, -0.8]]), (n, 2, 2))
    objk = obj + np.array([[0.0, 0.0], [0.05, 0.0]])
    bg = np.broadcast_to(np.array([[0.9, 0.9], [-0.9, 0.9]]), (n, 2, 2))
    parts = [home, objk, bg] + ([rng.uniform(-0.5, 0.5, (n, 1, 2))] if distractor else [])
    return jnp.asarray(np.concatenate(parts, 1), jnp.float32)


def _check_roles(roles, distractor=False):
    robot, obj = np.asarray(roles.robot), np.asarray(roles.object)
    np.testing.assert_allclose(robot.sum(), 1.0, atol=1e-6)
    np.testing.assert_allclose(obj.sum(), 1.0, atol=1e-6)
    assert robot[:2].min() > 0.3 and robot[2:].max() < 1e-5
    others = [0, 1, 4, 5] + ([6] if distractor else [])
    assert obj[2:4].min() > 0.3 and obj[others].max() < 1e-5


@pytest.mark.parametrize("n_demos", [1, 3])
def test_roles_from_one_or_several_demos_and_first_frames(n_demos):
    _check_roles(keypoint_roles(_z(_demos(n_demos)), _z(_firsts())))
    # A keypoint that jumps between places on its own, not with the object's group, is no object.
    _check_roles(keypoint_roles(_z(_demos(n_demos, distractor=True)), _z(_firsts(distractor=True))), True)


def test_roles_from_several_demos_alone():
    _check_roles(keypoint_roles(_z(_demos(4))))


def test_roles_need_two_placements():
    with pytest.raises(ValueError, match=">= 2 placements"):
        keypoint_roles(_z(_demos())[:1])
    with pytest.raises(ValueError, match="first_feats"):
        keypoint_roles(_z(_demos()), _z(_firsts())[:, :3])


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


def test_robot_offsets_spread_is_the_rms_about_the_first_frames_mean():
    """First frames: the robot at home, the object moved by d; the offsets move by -d."""
    z = _z(_demos())
    roles = keypoint_roles(z)
    home = np.asarray(_demos())[0, 0]  # [K, 2]
    d = np.array([[0.1, 0.0], [-0.1, 0.0], [0.0, 0.2], [0.0, -0.2]])
    kp = np.repeat(home[None], 4, 0)
    obj = np.asarray(roles.object) > 0.1
    kp[:, obj] += d[:, None]
    spread = float(robot_offsets_spread(_z(jnp.asarray(kp)), roles))
    np.testing.assert_allclose(spread, np.sqrt((d ** 2).mean()), rtol=1e-4)


def test_several_demos_reject_an_object_keypoint_that_leaves_the_object():
    """A keypoint on the object at the first frame that follows the robot from step 3
    on: the demos' later frames show it (three demos); one demo cannot, and keeps it."""
    kp = np.asarray(_demos(3))
    drifter = kp[:, :, 2:3].copy()
    drifter[:, 3:] = kp[:, 3:, 0:1]  # from step 3 on it sits on robot keypoint 0
    with_drifter = jnp.asarray(np.concatenate([kp, drifter], 2))  # keypoint 6
    firsts = _z(jnp.concatenate([_firsts(), _firsts()[:, 2:3]], 1))
    obj = np.asarray(keypoint_roles(_z(with_drifter), firsts).object)
    assert obj[6] < 1e-5 and obj[2:4].min() > 0.3
    one = np.asarray(keypoint_roles(_z(with_drifter[:1]), firsts).object)
    assert one[6] > 0.2 and one[2:4].min() > 0.2


@pytest.mark.parametrize("n_demos", [1, 3])
def test_roles_from_where_the_first_frames_show_the_object(n_demos):
    """Given the object's location at each first frame, the keypoint that sits on it is the
    object; one that is displaced with it but 0.05 off (keypoint 3) weighs exp(-12.5) at one
    pixel = 0.01, and a drifter that follows the robot later is not needed to be seen."""
    demos, firsts = _z(_demos(n_demos)), _z(_firsts())
    at = jnp.concatenate([_demos(n_demos)[:, 0, 2], _firsts()[:, 2]])  # keypoint 2's place: the object's
    roles = keypoint_roles(demos, firsts, object_at=at, object_sigma=0.01)
    obj = np.asarray(roles.object)
    assert obj[2] > 0.999 and obj.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(np.asarray(roles.robot), np.asarray(keypoint_roles(demos, firsts).robot))
    wide = np.asarray(keypoint_roles(demos, firsts, object_at=at + 0.02, object_sigma=0.05).object)
    assert wide[2] > wide[3] > 0.1 and wide[[0, 1, 4, 5]].max() < 1e-5  # nearest first; far ones none
    with pytest.raises(ValueError, match="one location per first frame"):
        keypoint_roles(demos, firsts, object_at=at[1:], object_sigma=0.01)
