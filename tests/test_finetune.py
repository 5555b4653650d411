"""FISH with the encoder fine-tuned online (TrainConfig.finetune_encoder): the DDPG update
with an encoder trained through the critic, the replay's steps and demo index, and the
program's shapes."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax import ddpg
from fish_jax.replay import Batch, replay_add, replay_init, replay_sample

B, A, D, PIX = 16, 2, 6, 5
CFG = ddpg.DDPGConfig(hidden=32, actor_tile=1, critic_tile=1, critic_warmup=0, actor_delay=1,
                      actor_lr=1e-3, critic_lr=1e-3)
MASK = jnp.ones(A)


def _batch():
    k = jax.random.split(jax.random.PRNGKey(0), 6)
    obs, next_obs = jax.random.normal(k[0], (B, PIX)), jax.random.normal(k[1], (B, PIX))
    w = jax.random.normal(k[2], (PIX, D)) * 0.5
    a = lambda key: jax.random.uniform(key, (B, A), minval=-1, maxval=1)
    batch = Batch(z=obs @ w, a_b=a(k[3]), a_r=a(k[4]), reward=jnp.linspace(-1, 1, B), discount=jnp.full(B, 0.9),
                  next_z=next_obs @ w, next_a_b=a(k[5]), obs=obs, next_obs=next_obs)
    return batch, w


def _linear(batch):  # a linear "encoder" of the batch's (float) observations
    return lambda w, nxt, k: (batch.next_obs if nxt else batch.obs) @ w


def test_an_encoder_equal_to_the_stored_features_gives_the_plain_update_and_trains_by_the_critic():
    batch, w = _batch()
    state = ddpg.agent_init(jax.random.PRNGKey(1), CFG, D, A)
    plain, m_plain = ddpg.update(CFG, state, batch, MASK, jax.random.PRNGKey(2))
    tuned, m_tuned = ddpg.update(CFG, state._replace(encoder=w, encoder_opt=ddpg.adam(CFG.critic_lr).init(w)),
                                 batch, MASK, jax.random.PRNGKey(2), _linear(batch))
    for name in ("actor", "critic", "critic_target"):  # the features are z: the same update
        for x, y in zip(jax.tree.leaves(getattr(plain, name)), jax.tree.leaves(getattr(tuned, name))):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(m_plain["critic_loss"], m_tuned["critic_loss"], rtol=1e-6)
    # The encoder's step is Adam's first: -lr * sign of the critic loss's gradient in w, the
    # target read through the same w but held fixed.
    actor, critic = ddpg.networks(CFG, A)
    next_a = actor.apply(state.actor, batch.next_z, batch.next_a_b)
    k1, _ = jax.random.split(jax.random.PRNGKey(2))
    next_a = jnp.clip(next_a + ddpg.explore_noise(k1, next_a.shape, CFG.std, CFG.std_clip), -1, 1)
    target = batch.reward + batch.discount * jnp.minimum(*critic.apply(state.critic_target, batch.next_z,
                                                                        batch.next_a_b, next_a))

    def loss(w_):
        q1, q2 = critic.apply(state.critic, batch.obs @ w_, batch.a_b, batch.a_r)
        return jnp.mean((q1 - target) ** 2) + jnp.mean((q2 - target) ** 2)

    g = jax.grad(loss)(w)
    assert float(jnp.min(jnp.abs(g))) > 1e-6  # every entry's sign is meaningful
    np.testing.assert_allclose(tuned.encoder - w, -CFG.critic_lr * jnp.sign(g), rtol=1e-3)


def test_a_replay_with_frames_samples_each_transitions_steps_and_demo():
    buf = replay_init(4, 5, 1, A, frame_shape=(1, 1, 1))
    code = jnp.arange(3)[:, None] * 10 + jnp.arange(6)[None]  # episode e, frame t -> 10 e + t
    frames = code[..., None, None, None].astype(jnp.uint8)
    buf = replay_add(buf, code[..., None].astype(jnp.float32), jnp.zeros((3, 6, A)), jnp.zeros((3, 5, A)),
                     jnp.ones((3, 5)), frames, demo_idx=jnp.array([2, 0, 1]))
    b = replay_sample(buf, jax.random.PRNGKey(0), 64, 3, 0.9)
    episode = b.z[:, 0].astype(jnp.int32) // 10
    np.testing.assert_array_equal(b.t, b.z[:, 0].astype(jnp.int32) % 10)
    np.testing.assert_array_equal(b.next_t, b.next_z[:, 0].astype(jnp.int32) % 10)
    np.testing.assert_array_equal(b.demo_idx, jnp.array([2, 0, 1])[episode])
    assert len(set(np.asarray(episode).tolist())) == 3 and bool(jnp.all(b.next_t > b.t))


TINY = ("frames=40", "parallel_envs=2", "bc_steps=2", "bc_batch=4", "seed_frames=20", "ddpg.hidden=16",
        "finetune_batch=4", "bc_object_frames=4", "finetune_encoder=true")


def test_the_programs_trace_with_the_encoder_beside_the_actor(peg_env, peg_demos):
    """The whole FISH program with the fine-tuned encoder traced, not compiled: the agent
    carries the encoder, the replay the frames and demo indices, the evaluation acts with both."""
    from experiments import common
    from fish_jax.recipes import make_config
    from fish_jax.train import acting_params, make_train
    cfg = make_config("fish", common.task_facts(peg_env), list(TINY))
    program = make_train(*common.train_inputs(peg_env, peg_demos, cfg), cfg)
    carry, metrics = jax.eval_shape(program.train, jax.random.PRNGKey(0))
    assert metrics["rounds"]["eval_success"].shape == (1,)
    assert carry.replay.frames.shape == (2, 21, 84, 84, 3) and carry.replay.demo_idx.shape == (2,)
    bc = jax.eval_shape(program.pretrain, jax.random.PRNGKey(0))[0]
    assert jax.tree.map(lambda x: x.shape, carry.agent.encoder) == \
        jax.tree.map(lambda x: x.shape, bc["params"]["encoder"])
    assert set(acting_params(carry.agent)) == {"actor", "encoder"}
    plain = make_config("fish", common.task_facts(peg_env), list(TINY[:-1]))
    carry_plain, _ = jax.eval_shape(make_train(*common.train_inputs(peg_env, peg_demos, plain), plain).train,
                                    jax.random.PRNGKey(0))
    assert carry_plain.agent.encoder is None and carry_plain.replay.frames is None


def test_bad_configs_are_refused(peg_env, peg_demos):
    from experiments import common
    from fish_jax.recipes import make_config
    from fish_jax.train import ConfigError, make_train
    base = make_config("fish", common.task_facts(peg_env), list(TINY))
    for cfg in (base.replace(method="rot"), base.replace(schedule="interleaved", seed_frames=40)):
        with pytest.raises(ConfigError, match="finetune_encoder is FISH's"):
            make_train(*common.train_inputs(peg_env, peg_demos, cfg), cfg)
