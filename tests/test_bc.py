"""BC pretraining learns a synthetic pixel task; the BC update is vmappable over seeds."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax.bc import BCPolicy, bc_init, bc_loss, bc_update, pretrain_bc, remaining_motion

H = 32


def synthetic(n_demos=3, t=10, seed=0):
    """A bright 6x6 square on a dark image; the action is the square's (row, col) in [-1, 1]."""
    rng = np.random.default_rng(seed)
    pos = rng.integers(4, H - 10, size=(n_demos, t + 1, 2))
    pix = np.full((n_demos, t + 1, H, H, 3), 20, np.uint8)
    for i in range(n_demos):
        for j in range(t + 1):
            r, c = pos[i, j]
            pix[i, j, r:r + 6, c:c + 6] = (230, 200, 40)
    actions = (pos[:, :t] - (H - 6) / 2) / ((H - 6) / 2)
    return jnp.asarray(pix), jnp.asarray(actions, jnp.float32)


@pytest.fixture(scope="module")
def pretrained():
    pix, act = synthetic()
    model = BCPolicy(action_dim=2, feature_dim=64, hidden=128)
    params, losses = jax.jit(lambda k: pretrain_bc(k, model, pix, act, steps=400, batch_size=16, lr=1e-3, pad=0))(
        jax.random.PRNGKey(0))
    return model, params, np.asarray(losses), pix, act


def test_zero_steps_give_the_initial_parameters():
    pix, act = synthetic()
    model = BCPolicy(action_dim=2, feature_dim=64, hidden=128)
    params, losses = pretrain_bc(jax.random.PRNGKey(3), model, pix, act, steps=0)
    assert losses.shape == (0,)
    initial = bc_init(jax.random.split(jax.random.PRNGKey(3))[0], model, pix.shape[2:]).params
    jax.tree.map(np.testing.assert_array_equal, params, initial)


def test_bc_pretraining_fits(pretrained):
    model, params, losses, pix, act = pretrained
    baseline = float(jnp.var(act))  # predicting the mean action
    mse = float(jnp.mean((model.apply(params, pix[:, :-1].reshape(-1, H, H, 3)) - act.reshape(-1, 2)) ** 2))
    # measured: about 1e-3 after 400 steps (baseline about 0.25)
    assert mse < 0.02 < baseline, (mse, baseline)
    assert losses[-20:].mean() < 0.2 * losses[:20].mean()


def test_bc_update_vmapped_equals_separate():
    pix, act = synthetic(seed=1)
    model = BCPolicy(action_dim=2, feature_dim=32, hidden=64)
    obs, acts = pix[:, 0], act[:, 0]
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    states = jax.vmap(lambda k: bc_init(k, model, (H, H, 3)))(keys)
    step = lambda s, k: bc_update(s, model, obs, acts, k)
    batched, losses = jax.jit(jax.vmap(step))(states, keys)
    for i in range(4):
        single, loss = jax.jit(step)(jax.tree.map(lambda x: x[i], states), keys[i])
        np.testing.assert_allclose(float(loss), float(losses[i]), rtol=1e-5)
        for a, b in zip(jax.tree.leaves(single.params), jax.tree.leaves(jax.tree.map(lambda x: x[i], batched.params))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_keypoint_encoder_bc_fits_the_square():
    """The spatial-softmax head locates the square well enough for BC to fit its position."""
    pix, act = synthetic()
    model = BCPolicy(action_dim=2, hidden=128, encoder_head="keypoints")
    params, _ = jax.jit(lambda k: pretrain_bc(k, model, pix, act, steps=400, batch_size=16, lr=1e-3, pad=0))(
        jax.random.PRNGKey(0))
    mse = float(jnp.mean((model.apply(params, pix[:, :-1].reshape(-1, H, H, 3)) - act.reshape(-1, 2)) ** 2))
    assert mse < 0.02 < float(jnp.var(act)), mse


def test_remaining_motion_is_the_sum_of_the_remaining_actions():
    a = jax.random.normal(jax.random.PRNGKey(0), (2, 5, 3))
    brute = np.stack([np.asarray(a[:, t:]).sum(1) for t in range(5)], 1)
    np.testing.assert_allclose(remaining_motion(a), brute, rtol=1e-5, atol=1e-6)


def test_aux_loss_adds_the_weighted_remaining_motion_error():
    pix, act = synthetic(seed=2)
    model = BCPolicy(action_dim=2, feature_dim=32, hidden=64, remaining_head=True)
    params = bc_init(jax.random.PRNGKey(0), model, (H, H, 3)).params
    obs, acts, rem = pix[:, 0], act[:, 0], remaining_motion(act)[:, 0]
    a, r = model.apply(params, obs, method=BCPolicy.all_heads)
    expect = float(jnp.mean((a - acts) ** 2) + 0.5 * jnp.mean((r - rem) ** 2))
    np.testing.assert_allclose(float(bc_loss(params, model, obs, acts, rem, 0.5)), expect, rtol=1e-5)
    np.testing.assert_allclose(float(bc_loss(params, model, obs, acts, rem, 0.0)),
                               float(jnp.mean((a - acts) ** 2)), rtol=1e-5)
    with pytest.raises(ValueError, match="remaining_head"):
        pretrain_bc(jax.random.PRNGKey(0), BCPolicy(action_dim=2), pix, act, steps=1, aux_weight=1.0)


def test_progress_reports_every_k_steps_and_leaves_the_result_unchanged():
    pix, act = synthetic()
    model = BCPolicy(action_dim=2, feature_dim=32, hidden=64)
    seen = []
    train = lambda k, progress=None: pretrain_bc(k, model, pix, act, steps=30, batch_size=8, pad=2,
                                                 progress=progress, progress_every=10)
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    with_progress = jax.jit(jax.vmap(lambda k: train(k, seen.append)))(keys)
    jax.effects_barrier()
    plain = jax.jit(jax.vmap(train))(keys)
    steps = [int(s) for s in seen]
    assert sorted(set(steps)) == [10, 20, 30] and len(steps) in (3, 6)  # once per step, or per step and seed
    jax.tree.map(np.testing.assert_array_equal, with_progress, plain)


def test_crop_move_is_how_far_the_content_moves_between_two_crops():
    """A single bright pixel, cropped at two offsets: its move (in keypoint units) is crop_move's."""
    from fish_jax.bc import crop_move
    from fish_jax.encoder import random_shift_with_offsets
    from fish_jax.object_location import keypoint_pixel
    img = jnp.zeros((6, H, H, 3), jnp.uint8).at[:, 14, 18].set(255)  # row 14, column 18
    a, offs_a = random_shift_with_offsets(jax.random.PRNGKey(0), img, 4)
    b, offs_b = random_shift_with_offsets(jax.random.PRNGKey(1), img, 4)
    where = lambda x: np.stack(np.unravel_index(np.asarray(x[..., 0]).reshape(6, -1).argmax(1), (H, H)), 1)[:, ::-1]
    moved_px = where(b) - where(a)  # (x, y)
    assert np.abs(moved_px).max() > 0
    np.testing.assert_allclose(np.asarray(crop_move(offs_a, offs_b, 4, (H, H))), moved_px * keypoint_pixel(H),
                               rtol=1e-5, atol=1e-7)


def test_equivariance_term_is_zero_for_keypoints_that_move_with_the_image():
    from fish_jax.bc import equivariance_loss
    z = jax.random.normal(jax.random.PRNGKey(0), (4, 10))  # K = 5 keypoints, x then y
    shift = jax.random.normal(jax.random.PRNGKey(1), (4, 2))
    moved = jnp.concatenate([z[:, :5] + shift[:, :1], z[:, 5:] + shift[:, 1:]], 1)
    assert float(equivariance_loss(z, moved, shift)) < 1e-10
    np.testing.assert_allclose(float(equivariance_loss(z, z, shift)), float(jnp.mean(jnp.sum(shift ** 2, 1))), rtol=1e-5)
    pix, act = synthetic(seed=3)
    model = BCPolicy(action_dim=2, hidden=32, encoder_head="keypoints")
    params = bc_init(jax.random.PRNGKey(0), model, (H, H, 3)).params
    obs, acts = pix[:, 0], act[:, 0]
    plain = float(bc_loss(params, model, obs, acts))
    with_term = float(bc_loss(params, model, obs, acts, shifted_obs=obs[:2], shift=jnp.full((2, 2), 0.1),
                              equivariance_weight=2.0))
    zk = model.apply(params, obs[:2], method=BCPolicy.encode)
    np.testing.assert_allclose(with_term, plain + 2.0 * float(equivariance_loss(zk, zk, jnp.full((2, 2), 0.1))),
                               rtol=1e-5)
    with pytest.raises(ValueError, match="equivariance_weight > 0 needs the keypoint encoder"):
        pretrain_bc(jax.random.PRNGKey(0), BCPolicy(action_dim=2), pix, act, steps=1, equivariance_weight=1.0)
