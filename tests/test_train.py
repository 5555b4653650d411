"""make_train's config checks and shapes; the perception-free diagnostic's adapter (state features as z)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import common
from experiments.diagnostics.state import state_observation
from fish_jax import ddpg
from fish_jax.train import ConfigError, Demos, TrainConfig, make_train, offset_mask


def test_state_adapter_gives_the_demos_state_features_that_follow_the_expert(peg_env, peg_demos):
    fns, demos = state_observation(peg_env, peg_demos)
    f = np.asarray(demos.pixels)
    n, t1 = peg_demos.actions.shape[0], peg_demos.actions.shape[1] + 1
    assert f.shape == (n, t1, 8)
    np.testing.assert_array_equal(demos.actions, peg_demos.actions)
    first = fns.obs(fns.reset(jax.random.PRNGKey(0), jnp.asarray(peg_demos.placements[0])))
    np.testing.assert_allclose(first, f[0, 0], atol=1e-6)  # the env's obs are the same features
    np.testing.assert_allclose(f[:, :, 3:5], 10 * peg_demos.placements[:, None].repeat(t1, 1), atol=1e-6)
    assert np.all(np.abs(f[:, -1, 5:7]) < 10 * 0.01)  # the expert ends over the cup's axis
    np.testing.assert_allclose(f[:, :, 7], np.arange(t1)[None].repeat(n, 0) / (t1 - 1), atol=1e-6)


def test_config_errors(peg_env):
    fns = common.env_fns(peg_env)._replace(obs=peg_env.state_features)
    demos = Demos(pixels=jnp.zeros((3, 21, 8)), actions=jnp.zeros((3, 20, 3)))
    with pytest.raises(ConfigError, match="vinn or openloop"):
        make_train(fns, demos, TrainConfig(encoder="identity", base="bc"))
    with pytest.raises(ConfigError, match="valid: vinn, openloop, bc"):
        make_train(fns, demos, TrainConfig(encoder="identity", base="replay"))
    with pytest.raises(ConfigError, match="valid: guided, semi, unguided"):
        make_train(fns, demos, TrainConfig(encoder="identity", guidance="half"))
    with pytest.raises(ConfigError, match="valid: cosine, euclidean"):
        make_train(fns, demos, TrainConfig(encoder="identity", ot_cost="l2"))
    with pytest.raises(ConfigError, match=r"ot_dims must be .* \[0, 8\)"):
        make_train(fns, demos, TrainConfig(encoder="identity", ot_dims=(2, 8)))
    with pytest.raises(ConfigError, match="valid: z, relational"):
        make_train(fns, demos, TrainConfig(encoder="identity", ot_features="edges"))
    with pytest.raises(ConfigError, match="needs the keypoint encoder"):
        make_train(fns, demos, TrainConfig(encoder="identity", ot_features="relational"))
    with pytest.raises(ConfigError, match="valid: z, relational"):
        make_train(fns, demos, TrainConfig(encoder="identity", agent_features="pixels"))
    with pytest.raises(ConfigError, match="needs the keypoint encoder"):
        make_train(fns, demos, TrainConfig(encoder="identity", agent_features="relational"))
    with pytest.raises(ConfigError, match="object term .* needs the keypoint encoder, got 'identity'"):
        make_train(fns, demos, TrainConfig(encoder="identity", bc_object_weight=1.0))
    with pytest.raises(ConfigError, match="equivariance term .* needs the keypoint encoder, got 'identity'"):
        make_train(fns, demos, TrainConfig(encoder="identity", bc_equivariance_weight=1.0))
    one = Demos(pixels=jnp.zeros((1, 21, 84, 84, 3), jnp.uint8), actions=jnp.zeros((1, 20, 3)))
    with pytest.raises(ConfigError, match="first round's 1 episodes give 2; raise parallel_envs"):
        make_train(common.env_fns(peg_env), one, TrainConfig(encoder="keypoints", bc_object_weight=1.0, parallel_envs=1,
                                                              ot_features="relational"))


def test_action_tiles_keep_the_papers_ratio_to_the_feature_width(peg_env):
    """a_b is tiled 100x (actor) / 50x (critic) against 512-d features; 8-d features get 2x / 1x."""
    fns = common.env_fns(peg_env)._replace(obs=peg_env.state_features)
    demos = Demos(pixels=jnp.zeros((3, 21, 8)), actions=jnp.zeros((3, 20, 3)))
    cfg = TrainConfig(encoder="identity", frames=40, parallel_envs=2, ddpg=ddpg.DDPGConfig(hidden=8, batch_size=4))
    carry, _ = make_train(fns, demos, cfg).init(jax.random.PRNGKey(0), {})
    first = lambda p: jax.tree.leaves(p["params"]["Dense_0"])[-1].shape[0]  # kernel [inputs, hidden]
    assert first(carry.agent.actor) == 8 + 2 * 3
    critic_in = {k: v["kernel"].shape[0] for k, v in carry.agent.critic["params"].items() if k.endswith("_0")}
    assert set(critic_in.values()) == {8 + 1 * 3 + 1 * 3}, critic_in


def test_keypoint_encoder_sets_the_feature_width(peg_env, peg_demos):
    """The keypoint head's z is 2 x 32 wide: make_train sizes VINN's keys, the actor and the tiles to it."""
    fns = common.env_fns(peg_env)
    cfg = TrainConfig(encoder="keypoints", frames=40, parallel_envs=2, bc_steps=1, bc_batch=2,
                      ddpg=ddpg.DDPGConfig(hidden=8, batch_size=4))
    program = make_train(fns, common.as_train_demos(peg_demos), cfg)
    bc = jax.eval_shape(program.pretrain, jax.random.PRNGKey(0))[0]
    carry, ctx = jax.eval_shape(program.init, jax.random.PRNGKey(0), bc)
    assert ctx.demo_feats.shape[-1] == 64
    first = lambda p: jax.tree.leaves(p["params"]["Dense_0"])[-1].shape[0]
    assert first(carry.agent.actor) == 64 + 12 * 3  # tiles 100 x 64/512 -> 12
    with pytest.raises(ConfigError, match="valid: dense, keypoints"):
        make_train(fns, common.as_train_demos(peg_demos), TrainConfig(encoder="pooled"))


def test_demo_deviation_is_zero_on_the_demos_own_frames_and_broadcasts():
    from fish_jax.train import with_demo_deviation
    demo_views = jax.random.normal(jax.random.PRNGKey(0), (3, 5, 4))  # [N, T+1, F]
    # one step of P = 3 episodes (demo 2, 0, 1 at step 3), as the rollout calls it
    idx, t = jnp.array([2, 0, 1]), jnp.asarray(3)
    out = with_demo_deviation(demo_views[idx, t], demo_views, idx, t)
    assert out.shape == (3, 8)
    np.testing.assert_array_equal(out[:, :4], demo_views[idx, t])
    np.testing.assert_array_equal(out[:, 4:], 0.0)
    # whole episodes [P, T+1, F], as the replay is filled: t along the episode, a demo per episode
    views = demo_views[idx] + 1.0
    out = with_demo_deviation(views, demo_views, idx[:, None], jnp.arange(5)[None])
    assert out.shape == (3, 5, 8)
    np.testing.assert_allclose(out[..., 4:], 1.0, rtol=1e-6)
    halved = with_demo_deviation(views, demo_views, idx[:, None], jnp.arange(5)[None], 2.0)
    np.testing.assert_array_equal(halved[..., :4], out[..., :4])
    np.testing.assert_allclose(halved[..., 4:], 0.5, rtol=1e-6)


def test_deviation_view_doubles_the_agent_input(peg_env, peg_demos):
    """agent_features="deviation": replay, actor and the rollout's agent view carry the relational
    view and its deviation from the demos' (2 x 64 numbers); the demos' views are in the context."""
    fns = common.env_fns(peg_env)
    cfg = TrainConfig(encoder="keypoints", agent_features="deviation", base="openloop", frames=40,
                      parallel_envs=2, bc_steps=1, bc_batch=2, ddpg=ddpg.DDPGConfig(hidden=8, batch_size=4))
    program = make_train(fns, common.as_train_demos(peg_demos), cfg)
    bc = jax.eval_shape(program.pretrain, jax.random.PRNGKey(0))[0]
    carry, ctx = jax.eval_shape(program.init, jax.random.PRNGKey(0), bc)
    assert carry.replay.feats.shape[-1] == 128
    assert ctx.demo_agent_views.shape == (peg_demos.actions.shape[0], peg_demos.actions.shape[1] + 1, 64)
    ep = jax.eval_shape(program.rollout, ctx, carry.agent.actor, jnp.zeros((2, 2)), jax.random.PRNGKey(1))
    assert ep["demo_idx"].shape == (2,) and ep["a_r"].shape == (2, 20, 3)


def test_interleaved_schedule_traces_with_the_rounds_metrics(peg_env):
    """The interleaved schedule (P = 1, updates inside the episode) traces through `rounds`
    with the same per-round metrics as the rounds schedule; the CLI run is a slow test."""
    fns = common.env_fns(peg_env)._replace(obs=peg_env.state_features)
    demos = Demos(pixels=jnp.zeros((3, 21, 8)), actions=jnp.zeros((3, 20, 3)))
    shapes = {}
    for schedule in ("rounds", "interleaved"):
        cfg = TrainConfig(encoder="identity", frames=60, parallel_envs=1, seed_frames=20, schedule=schedule,
                          ddpg=ddpg.DDPGConfig(hidden=8, batch_size=4))
        program = make_train(fns, demos, cfg)
        carry, ctx = jax.eval_shape(program.init, jax.random.PRNGKey(0), {})
        carry, metrics = jax.eval_shape(lambda c, x: program.rounds(c, x, 2), carry, ctx)
        shapes[schedule] = jax.tree.map(lambda a: a.shape, metrics)
    assert shapes["interleaved"] == shapes["rounds"] and shapes["rounds"]["updates"] == (2,)


def test_offset_masks_of_the_guidance_variants(peg_env):
    fns = common.env_fns(peg_env)
    np.testing.assert_array_equal(offset_mask("guided", fns), [1, 1, 0])
    np.testing.assert_array_equal(offset_mask("unguided", fns), [1, 1, 1])
    fns = fns._replace(guide_mask=np.array([0.3, 1.0, 0.0]))  # key insertion's
    np.testing.assert_array_equal(offset_mask("semi", fns), [1, 1, 0])  # the guided axes at full weight
    np.testing.assert_array_equal(offset_mask("semi", fns._replace(semi_guide_mask=np.array([1, 1, 1, 0]))), [1, 1, 1, 0])


def test_frames_is_a_budget_of_whole_rounds(peg_env):
    """15-step episodes in rounds of 10 give 13 rounds (1950 frames) of 2000, never more;
    fewer frames than one round is refused."""
    from types import SimpleNamespace
    cfg = TrainConfig(frames=2000, parallel_envs=10).for_env(SimpleNamespace(episode_length=15))
    assert cfg.rounds == 13 and cfg.rounds * cfg.episode_frames == 1950
    assert TrainConfig(frames=2000).for_env(SimpleNamespace(episode_length=20)).rounds == 10
    assert TrainConfig(method="bc", frames=2000).rounds == 0
    demos = Demos(pixels=jnp.zeros((3, 21, 8)), actions=jnp.zeros((3, 20, 3)))
    fns = common.env_fns(peg_env)._replace(obs=peg_env.state_features)
    with pytest.raises(ConfigError, match=r"frames=30 is less than one round's frames \(2 x 20 = 40\)"):
        make_train(fns, demos, TrainConfig(encoder="identity", frames=30, parallel_envs=2))


def test_ot_epsilon_reaches_the_reward(peg_env):
    """TrainConfig.ot_epsilon is the Sinkhorn epsilon of the OT reward the program computes."""
    from types import SimpleNamespace
    from fish_jax.ot import ot_rewards
    fns = common.env_fns(peg_env)._replace(obs=peg_env.state_features)
    demo_feats = jax.random.normal(jax.random.PRNGKey(1), (3, 21, 8))
    demos = Demos(pixels=demo_feats, actions=jnp.zeros((3, 20, 3)))
    z = jax.random.normal(jax.random.PRNGKey(2), (2, 21, 8))
    got = {}
    for eps in (0.01, 0.1):
        cfg = TrainConfig(encoder="identity", ot_cost="euclidean", ot_epsilon=eps, frames=40, parallel_envs=2,
                          ddpg=ddpg.DDPGConfig(hidden=8, batch_size=4))
        program = make_train(fns, demos, cfg)
        ctx = SimpleNamespace(demo_feats=demo_feats, roles=None)  # what the z view's reward reads
        got[eps] = np.asarray(program.rewards(ctx, {"z": z}))
        want = jax.vmap(lambda f: ot_rewards(f, ctx.demo_feats, cost="euclidean", epsilon=eps)[0])(z)[:, 1:]
        np.testing.assert_allclose(got[eps], np.asarray(want), rtol=1e-5, atol=1e-6)
    assert not np.allclose(got[0.01], got[0.1])
