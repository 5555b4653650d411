"""The placed object's image location from first frames, the keypoint geometry it is
mapped through, and BC's object term that puts a keypoint on it."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax.bc import BCPolicy, object_keypoint_loss, pretrain_bc
from fish_jax.encoder import Encoder, pixel_to_keypoint, random_shift, random_shift_with_offsets
from fish_jax.object_location import first_frame_object_pixels, shifted_pixels

H = 32


def scene(corners, size=4, background=40):
    """First frames: a fixed grey 'robot' bar and a coloured square at each (row, col) corner."""
    pix = np.full((len(corners), H, H, 3), background, np.uint8)
    pix[:, 2:6, 10:22] = 120  # stands still in every frame: part of the median
    for i, (r, c) in enumerate(corners):
        pix[i, r:r + size, c:c + size] = (220, 60, 30)
    return pix


def test_first_frame_object_pixels_finds_each_square():
    rng = np.random.default_rng(0)
    corners = rng.integers(8, H - 6, size=(12, 2))
    px = np.asarray(first_frame_object_pixels(jnp.asarray(scene(corners))))
    expect = corners[:, ::-1] + 1.5  # (x, y) of a 4-pixel square's centre
    np.testing.assert_allclose(px, expect, atol=1e-4)


def test_an_object_moved_by_less_than_its_size_is_registered_not_averaged():
    """A 14-pixel square with a dark slot, moved by up to 3 pixels: the median shows it,
    the difference centroid moves less far (0.85 here), the registration follows it (to 0.35 px:
    the median of hard-edged squares is not quite one of them)."""
    shifts = np.array([[0, 0], [2, -1], [-3, 1], [1, 3], [-2, -2], [3, 2], [-1, -3], [0, 2], [2, 0]])
    pix = np.full((len(shifts), H, H, 3), 40, np.uint8)
    pix[:, 2:6, 10:22] = 120  # the robot, still
    for i, (dy, dx) in enumerate(shifts):
        r, c = 10 + dy, 9 + dx
        pix[i, r:r + 14, c:c + 14] = (220, 220, 225)
        pix[i, r + 6:r + 8, c + 3:c + 11] = 10
    px = np.asarray(first_frame_object_pixels(jnp.asarray(pix)))
    moved = px - px.mean(0)
    np.testing.assert_allclose(moved, shifts[:, ::-1] - shifts[:, ::-1].mean(0), atol=0.35)
    assert 0.9 < np.polyfit(shifts[:, 1], px[:, 0], 1)[0] < 1.1
    # what the difference centroid alone gives: less than the motion
    from fish_jax.object_location import _difference_centroids
    f = jnp.asarray(pix, jnp.float32)
    centroids = np.asarray(_difference_centroids(f, jnp.median(f, 0), 0.1)[0])
    slope = np.polyfit(shifts[:, 1], centroids[:, 0], 1)[0]
    assert slope < 0.9


def test_first_frame_object_pixels_rejects_too_few_frames():
    with pytest.raises(ValueError, match="K >= 3"):
        first_frame_object_pixels(jnp.zeros((2, H, H, 3), jnp.uint8))


def test_shifted_pixels_follow_random_shift():
    img = np.zeros((5, H, H, 1), np.uint8)
    img[:, 14, 17] = 255  # one bright pixel at x=17, y=14, away from the edges
    out, offs = random_shift_with_offsets(jax.random.PRNGKey(1), jnp.asarray(img), 4)
    moved = shifted_pixels(jnp.tile(jnp.array([[17.0, 14.0]]), (5, 1)), offs, 4)
    for o, (x, y) in zip(np.asarray(out), np.asarray(moved)):
        assert o[int(y), int(x), 0] == 255 and o.sum() == 255
    np.testing.assert_array_equal(np.asarray(random_shift(jax.random.PRNGKey(1), jnp.asarray(img), 4)), np.asarray(out))


def test_pixel_to_keypoint_is_the_last_maps_receptive_field_centre():
    enc = Encoder(impl="conv", head="keypoints", num_filters=4)
    params = enc.init(jax.random.PRNGKey(0), jnp.zeros((1, H, H, 3), jnp.uint8))
    conv_params = {"params": {k: v for k, v in params["params"].items() if k.startswith("Conv")}}

    def last_map(x):
        h = x
        for i in range(4):
            p = conv_params["params"][f"Conv_{i}"]
            h = jax.lax.conv_general_dilated(h, p["kernel"], (2, 2) if i == 0 else (1, 1), "VALID",
                                             dimension_numbers=("NHWC", "HWIO", "NHWC")) + p["bias"]
        return h

    x = jnp.zeros((1, H, H, 3))
    n = last_map(x).shape[1]
    for j in (0, 3, n - 1):  # the input pixels a cell sees are centred on the pixel pixel_to_keypoint maps to it
        g = jax.grad(lambda x: last_map(x)[0, j, j].sum())(x)
        seen = np.nonzero(np.abs(np.asarray(g[0])).sum((1, 2)))[0]
        centre = (seen.min() + seen.max()) / 2
        assert float(pixel_to_keypoint(centre, H)) == pytest.approx(-1 + 2 * j / (n - 1))


def test_object_keypoint_loss_uses_the_nearest_keypoint():
    z = jnp.array([[0.0, 0.5, -0.5, 0.0, 0.5, 0.5]])  # keypoints (0, 0), (0.5, 0.5), (-0.5, 0.5)
    assert float(object_keypoint_loss(z, jnp.array([[0.4, 0.5]]))) == pytest.approx(0.01)
    assert float(object_keypoint_loss(z, jnp.array([[-0.5, 0.7]]))) == pytest.approx(0.04)


def test_bc_object_term_puts_a_keypoint_on_the_object():
    """The demo never moves the square; first frames at other placements with the object term
    make one keypoint follow it within a few pixels, where plain BC's do not."""
    rng = np.random.default_rng(1)
    frames = jnp.asarray(scene(rng.integers(8, H - 6, size=(24, 2))))
    demo = jnp.asarray(scene(np.tile([[16, 16]], (6, 1))))[None]  # one demo: the square at one place
    actions = jnp.zeros((1, 5, 2))
    model = BCPolicy(action_dim=2, hidden=32, encoder_head="keypoints", num_filters=8)
    train = lambda w: jax.jit(lambda k: pretrain_bc(k, model, demo, actions, steps=300, batch_size=4, lr=3e-3, pad=2,
                                                    object_frames=frames, object_weight=w, object_batch=8)[0])(
        jax.random.PRNGKey(0))
    test_corners = np.random.default_rng(2).integers(8, H - 6, size=(10, 2))
    test_frames = jnp.asarray(scene(test_corners))
    targets = jnp.stack([pixel_to_keypoint(jnp.asarray(test_corners[:, 1] + 1.5), H),
                         pixel_to_keypoint(jnp.asarray(test_corners[:, 0] + 1.5), H)], -1)
    err = {w: float(object_keypoint_loss(model.apply(train(w), test_frames, method=BCPolicy.encode), targets)) ** 0.5
           for w in (0.0, 10.0)}
    one_pixel = float(pixel_to_keypoint(1.0, H) - pixel_to_keypoint(0.0, H))  # in keypoint units
    assert err[10.0] < 3 * one_pixel < err[0.0], err


def test_object_term_needs_the_keypoint_encoder():
    with pytest.raises(ValueError, match="keypoint encoder"):
        pretrain_bc(jax.random.PRNGKey(0), BCPolicy(action_dim=2), jnp.zeros((1, 3, H, H, 3), jnp.uint8),
                    jnp.zeros((1, 2, 2)), steps=1, object_frames=jnp.zeros((4, H, H, 3), jnp.uint8), object_weight=1.0)


def test_peg_in_cup_first_frames_keep_the_difference_centroids(peg_env):
    """The cup moves further than its size: the registration explains almost nothing and
    the locations are the difference centroids, bit for bit."""
    from fish_jax.object_location import _difference_centroids, _registered_shifts
    placements = peg_env.sample_placements(jax.random.PRNGKey(3), 12)
    frames = jax.jit(jax.vmap(lambda p: peg_env.reset(jax.random.PRNGKey(0), p).obs))(placements)
    f = frames.astype(jnp.float32)
    median = jnp.median(f, 0)
    centroids, varying = _difference_centroids(f, median, 0.1)
    _, explained = _registered_shifts(f, median, varying, 16)
    assert float(jnp.median(explained)) < 0.05
    np.testing.assert_array_equal(np.asarray(first_frame_object_pixels(frames)), np.asarray(centroids))
