"""Play episodes (fish_jax.play) and BC's pair-motion target (fish_jax.bc)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax.bc import BCPolicy, bc_loss, pretrain_bc
from fish_jax.play import collect_play, past_motion, play_actions
from fish_jax.train import ConfigError, Demos, EnvFns, TrainConfig, make_train

T, A, H = 6, 2, 16


def _toy_env_fns():
    """A point robot: the state is its position; the frame is an H x H image lit at its pixel."""
    def obs(s):
        ij = jnp.clip(jnp.round(s["pos"] + H / 2).astype(jnp.int32), 0, H - 1)
        return jnp.zeros((H, H, 3), jnp.uint8).at[ij[0], ij[1]].set(255)

    return EnvFns(reset=lambda rng, p: {"pos": jnp.zeros(A), "t": jnp.zeros((), jnp.int32)},
                  step=lambda s, a: {"pos": s["pos"] + a, "t": s["t"] + 1}, obs=obs,
                  success=lambda s: jnp.asarray(False), dense_reward=lambda s: -jnp.linalg.norm(s["pos"]),
                  sample_placements=lambda rng, n: jax.random.uniform(rng, (n, 2)), eval_placements=np.zeros((2, 2)),
                  episode_length=T, action_size=A, guide_mask=np.array([1.0, 0.0]))


def test_play_actions_perturb_only_the_guided_axes():
    demo = jnp.tile(jnp.array([[0.5, -0.3]]), (2, T, 1))
    acts = jax.vmap(lambda k: play_actions(k, demo, jnp.array([1.0, 0.0]), drift=0.5, noise_std=0.5))(
        jax.random.split(jax.random.PRNGKey(0), 16))
    np.testing.assert_array_equal(acts[..., 1], np.float32(-0.3))  # unguided: the demo's action
    assert float(jnp.std(acts[..., 0])) > 0.1 and float(jnp.abs(acts).max()) <= 1.0


def test_collect_play_labels_each_frame_with_the_motion_so_far():
    fns = _toy_env_fns()
    demo = jnp.full((1, T, A), 0.5)
    pixels, motion = jax.jit(lambda k: collect_play(k, fns, demo, 3, drift=0.4, noise_std=0.3))(jax.random.PRNGKey(1))
    assert pixels.shape == (3, T + 1, H, H, 3) and motion.shape == (3, T + 1, A)
    np.testing.assert_array_equal(motion[:, 0], 0.0)
    np.testing.assert_allclose(motion[:, :, 1], 0.5 * np.arange(T + 1)[None].repeat(3, 0), atol=1e-6)
    # the toy robot's position is its past motion: the lit pixel is where the label says
    lit = np.argwhere(np.asarray(pixels[..., 0]) == 255)  # rows: episode, frame, i, j
    expect = np.clip(np.round(np.asarray(motion) + H / 2), 0, H - 1).astype(int)
    np.testing.assert_array_equal(lit[:, 2:], expect.reshape(-1, A))


def test_past_motion_is_the_exclusive_cumsum():
    a = jnp.arange(6.0).reshape(1, 3, 2)
    np.testing.assert_allclose(past_motion(a)[0], [[0, 0], [0, 1], [2, 4], [6, 9]])


def test_pair_motion_term_reads_the_feature_difference():
    model = BCPolicy(action_dim=A, feature_dim=16, hidden=16, motion_head=True)
    params = model.init(jax.random.PRNGKey(0), jnp.zeros((1, 84, 84, 3), jnp.uint8), method=BCPolicy.all_heads)
    rng = np.random.default_rng(0)
    obs = jnp.asarray(rng.integers(0, 255, (4, 84, 84, 3)), jnp.uint8)
    acts = jnp.zeros((4, A))
    pairs = jnp.asarray(rng.integers(0, 255, (3, 84, 84, 6)), jnp.uint8)
    target = jnp.asarray(rng.normal(size=(3, A)), jnp.float32)
    act_only = bc_loss(params, model, obs, acts)
    z = lambda o: model.apply(params, o, method=BCPolicy.all_heads)[2]
    pred = z(pairs[..., 3:]) - z(pairs[..., :3])
    expect = act_only + 0.5 * jnp.mean((pred - target) ** 2)
    np.testing.assert_allclose(float(bc_loss(params, model, obs, acts, pairs=pairs, pair_motion=target,
                                             motion_weight=0.5)), float(expect), rtol=1e-5)
    # a pair of one frame twice with no motion costs nothing beyond the actions
    same = jnp.concatenate([pairs[..., :3], pairs[..., :3]], -1)
    np.testing.assert_allclose(float(bc_loss(params, model, obs, acts, pairs=same, pair_motion=jnp.zeros((3, A)),
                                             motion_weight=0.5)), float(act_only), rtol=1e-6)


def test_play_bad_input():
    pix, act = jnp.zeros((1, T + 1, 84, 84, 3), jnp.uint8), jnp.zeros((1, T, A))
    with pytest.raises(ValueError, match="motion_head"):
        pretrain_bc(jax.random.PRNGKey(0), BCPolicy(action_dim=A), pix, act, steps=1, motion_weight=1.0)
    with pytest.raises(ValueError, match="play_pixels"):
        pretrain_bc(jax.random.PRNGKey(0), BCPolicy(action_dim=A, motion_head=True), pix, act, steps=1,
                    motion_weight=1.0, play_batch=2)
    fns, demos = _toy_env_fns(), Demos(pixels=jnp.zeros((1, T + 1, H, H, 3), jnp.uint8), actions=jnp.zeros((1, T, A)))
    with pytest.raises(ConfigError, match="leaving none for phase 2"):
        make_train(fns, demos, TrainConfig(frames=60, play_episodes=10))
    with pytest.raises(ConfigError, match="bc_motion_weight > 0"):
        make_train(fns, demos, TrainConfig(play_episodes=2, bc_motion_weight=0.0))


def test_make_train_pretrains_on_play_frames():
    """Phase 1 with play: the play rollout runs inside the jitted pretrain and the motion head is trained."""
    fns = _toy_env_fns()
    demos = Demos(pixels=jnp.zeros((2, T + 1, H, H, 3), jnp.uint8), actions=jnp.full((2, T, A), 0.3))
    cfg = TrainConfig(frames=60, parallel_envs=2, play_episodes=2, bc_steps=3, bc_batch=4, bc_play_batch=2,
                      encoder="keypoints", bc_lr=1e-2)
    params, losses = jax.jit(make_train(fns, demos, cfg).pretrain)(jax.random.PRNGKey(0))
    assert losses.shape == (3,) and bool(jnp.isfinite(losses).all())
    assert "motion" in params["params"]
    # without play the same program has no motion head and a different (smaller) loss
    params0, losses0 = jax.jit(make_train(fns, demos, cfg.replace(play_episodes=0)).pretrain)(jax.random.PRNGKey(0))
    assert "motion" not in params0["params"] and float(losses0[0]) < float(losses[0])


def test_play_frames_come_out_of_the_online_budget():
    cfg = TrainConfig(frames=2000, parallel_envs=10, play_episodes=10).for_env(_toy_env_fns())
    assert cfg.play_frames == 60 and cfg.rounds == -(-(2000 - 60) // 60)
