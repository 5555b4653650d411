"""ROT's agent (fish_jax.rot): BC initialisation, where each loss's gradient goes, the soft
Q-filter, the BC term, RDAC's discriminator; and the methods' programs in fish_jax.train."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax import ddpg, rot
from fish_jax.bc import BCPolicy
from fish_jax.replay import Batch, replay_add, replay_init, replay_sample

A, B, HW = 3, 8, 84


@pytest.fixture(scope="module")
def setup():
    model = BCPolicy(action_dim=A, encoder_head="keypoints", hidden=32)
    obs = jax.random.randint(jax.random.PRNGKey(0), (B, HW, HW, 3), 0, 256).astype(jnp.uint8)
    params = model.init(jax.random.PRNGKey(1), obs[:1], method=BCPolicy.all_heads)
    feat = 64  # the keypoint encoder's 2 x 32
    batch = Batch(z=jnp.zeros((B, feat)), a_b=jax.random.uniform(jax.random.PRNGKey(2), (B, A), minval=-1, maxval=1),
                  a_r=jax.random.uniform(jax.random.PRNGKey(3), (B, A), minval=-1, maxval=1),
                  reward=jnp.linspace(-1, 1, B), discount=jnp.full(B, 0.97), next_z=jnp.zeros((B, feat)),
                  next_a_b=jnp.zeros((B, A)), obs=obs, next_obs=obs[::-1])
    demo_actions = jnp.full((B, A), 0.5)
    # one compiled scan of updates per static config (bc_weight, pad, discriminator); the rest are leaves
    run = jax.jit(lambda cfg, agent, keys: jax.lax.scan(
        lambda a, k: rot.update(cfg, model, a, batch, obs, demo_actions, k), agent, keys))
    return model, params, obs, batch, demo_actions, feat, run


def config(**kw):
    d = dict(hidden=32, critic_tile=1, critic_warmup=0, actor_delay=1, actor_lr=1e-4, critic_lr=1e-4)
    d.update({k: kw.pop(k) for k in list(kw) if k in d})
    return rot.RotConfig(ddpg=ddpg.DDPGConfig(**d), **kw)


def test_the_agent_starts_as_the_bc_policy(setup):
    model, params, obs, *_ = setup
    agent = rot.agent_init(jax.random.PRNGKey(4), config(), model, params, 64, 64)
    np.testing.assert_allclose(rot.act(config(), model, agent.actor, obs), model.apply(params, obs), atol=1e-6)
    noisy = rot.act(config(std=0.1, std_clip=0.3), model, agent.actor, obs, eps=jnp.ones((B, A)))
    np.testing.assert_allclose(noisy, jnp.clip(model.apply(params, obs) + 0.1, -1, 1), atol=1e-6)


def test_the_encoder_trains_through_the_critic_and_the_head_only_through_the_actor(setup):
    model, params, _, _, _, _, run = setup
    changed = lambda a, b: any(not np.allclose(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    for warmup, head_moves in ((10, False), (0, True)):
        cfg = config(critic_warmup=warmup, pad=0)
        agent = rot.agent_init(jax.random.PRNGKey(4), cfg, model, params, 64, 64)
        new, _ = run(cfg, agent, jax.random.split(jax.random.PRNGKey(5), 2))
        assert changed(new.actor["encoder"], agent.actor["encoder"])  # the critic's gradient reaches it
        assert changed(new.actor["head"], agent.actor["head"]) == head_moves  # gated by the critic warm-up
        assert changed(new.critic, agent.critic) and changed(new.critic_target, agent.critic_target)


def test_the_soft_q_filter_is_the_fraction_where_the_bc_action_rates_higher(setup):
    """Without noise (std 0) and shift (pad 0) the filter is computable by hand from the
    updated critic: the fraction of the batch where Q(s, a_BC) > Q(s, pi(s))."""
    model, params, obs, batch, _, feat, run = setup
    cfg = config(std=0.0, std_clip=0.0, pad=0, bc_weight=0.5)
    agent = rot.agent_init(jax.random.PRNGKey(6), cfg, model, params, feat, feat)
    new, m = run(cfg, agent, jax.random.PRNGKey(7)[None])
    z = rot.encode(model, agent.actor["encoder"], obs)
    mu = rot.head_action(model, agent.actor["head"], z)
    critic = ddpg.Critic(32, 1, use_base_action=False)
    q = lambda a: jnp.minimum(*critic.apply(new.critic, z, jnp.zeros((B, 0)), a))
    expected = float(jnp.mean(q(batch.a_b) > q(mu)))
    assert 0 < expected < 1  # the check means something
    assert float(m["q_filter"][0]) == pytest.approx(expected)
    _, m0 = run(config(std=0.0, std_clip=0.0, pad=0, bc_weight=0.0), agent, jax.random.PRNGKey(7)[None])
    assert float(m0["q_filter"][0]) == 0.0  # IRL from scratch: no BC term, no filter


def test_without_the_bc_term_the_update_does_not_encode_the_demo_frames(setup):
    """IRL from scratch (bc_weight 0) builds no BC branch: one encoder pass fewer."""
    model, params, obs, batch, demo_actions, feat, _ = setup
    convs = {}
    for w in (0.0, 0.03):
        cfg = config(bc_weight=w)
        agent = rot.agent_init(jax.random.PRNGKey(6), cfg, model, params, feat, feat)
        jaxpr = jax.make_jaxpr(lambda a: rot.update(cfg, model, a, batch, obs, demo_actions,
                                                    jax.random.PRNGKey(0)))(agent)
        convs[w] = str(jaxpr).count("custom_vjp_call")  # the encoder's conv layers (fish_jax.encoder)
    n_layers = sum(k.startswith("Conv") for k in params["params"]["encoder"])
    assert convs[0.03] - convs[0.0] == n_layers > 0, (convs, n_layers)


def test_the_bc_term_pulls_the_actor_to_the_demo_actions(setup):
    model, params, obs, _, demo_actions, feat, run = setup
    err = {}
    for w in (0.0, 1.0):
        cfg = config(actor_lr=1e-3, critic_lr=1e-6, bc_weight=w, pad=0)
        agent = rot.agent_init(jax.random.PRNGKey(8), cfg, model, params, feat, feat)
        new, m = run(cfg, agent, jax.random.split(jax.random.PRNGKey(9), 60))
        err[w] = float(jnp.mean((rot.act(cfg, model, new.actor, obs) - demo_actions) ** 2))
        start = float(jnp.mean((rot.act(cfg, model, agent.actor, obs) - demo_actions) ** 2))
    assert float(jnp.mean(m["q_filter"])) > 0.1
    assert err[1.0] < 0.5 * start and err[1.0] < 0.5 * err[0.0], (start, err)


def test_the_discriminators_gradient_penalty_matches_finite_differences():
    cfg = rot.RotConfig(ddpg=ddpg.DDPGConfig(hidden=16), discriminator=True, disc_penalty=1.0)
    z = jax.random.normal(jax.random.PRNGKey(0), (6, 5))
    disc = rot.Discriminator(16).init(jax.random.PRNGKey(1), z)
    # agent and demo batches equal: every interpolate is the point itself, whatever the mix
    with_penalty = rot.discriminator_loss(disc, cfg, z, z, jax.random.PRNGKey(2))
    without = rot.discriminator_loss(disc, cfg.replace(disc_penalty=0.0), z, z, jax.random.PRNGKey(2))
    d = lambda x: np.asarray(rot.discriminator_reward(disc, cfg, jnp.asarray(x, jnp.float32)), np.float64)
    h, zs = 1e-2, np.asarray(z, np.float64)
    grads = np.stack([(d(zs + h * np.eye(5)[i]) - d(zs - h * np.eye(5)[i])) / (2 * h) for i in range(5)], -1)
    expected = np.mean((np.linalg.norm(grads, axis=-1) - 1) ** 2)
    assert float(with_penalty - without) == pytest.approx(expected, rel=2e-2)


def test_the_discriminator_learns_to_reward_demo_like_features():
    cfg = rot.RotConfig(ddpg=ddpg.DDPGConfig(hidden=32), discriminator=True, disc_lr=1e-3)
    demo = jax.random.normal(jax.random.PRNGKey(0), (64, 4)) * 0.3 + 1.0
    agent = jax.random.normal(jax.random.PRNGKey(1), (64, 4)) * 0.3 - 1.0
    disc = rot.Discriminator(32).init(jax.random.PRNGKey(2), demo)
    opt = ddpg.adam(cfg.disc_lr)

    def step(c, k):
        p, s = c
        g = jax.grad(rot.discriminator_loss)(p, cfg, agent, demo, k)
        u, s = opt.update(g, s, p)
        return (jax.tree.map(lambda a, b: a + b, p, u), s), None

    (disc, _), _ = jax.lax.scan(step, (disc, opt.init(disc)), jax.random.split(jax.random.PRNGKey(3), 200))
    r_demo, r_agent = rot.discriminator_reward(disc, cfg, demo), rot.discriminator_reward(disc, cfg, agent)
    assert float(r_demo.min()) > float(r_agent.max())  # log D - log(1 - D): demo-like frames score higher


def test_a_replay_with_frames_samples_the_frames_of_its_transitions():
    buf = replay_init(4, 5, 1, A, frame_shape=(2, 2, 1))
    code = (jnp.arange(3)[:, None] * 10 + jnp.arange(6)[None])  # episode e, frame t -> 10 e + t
    frames = jnp.broadcast_to(code[..., None, None, None], (3, 6, 2, 2, 1)).astype(jnp.uint8)
    buf = replay_add(buf, code[..., None].astype(jnp.float32), jnp.zeros((3, 6, A)), jnp.zeros((3, 5, A)),
                     jnp.ones((3, 5)), frames)
    b = replay_sample(buf, jax.random.PRNGKey(0), 64, 3, 0.9)
    np.testing.assert_array_equal(b.obs[:, 0, 0, 0], b.z[:, 0].astype(jnp.uint8))
    np.testing.assert_array_equal(b.next_obs[:, 0, 0, 0], b.next_z[:, 0].astype(jnp.uint8))
    with pytest.raises(ValueError, match="frames must be given"):
        replay_add(buf, code[..., None].astype(jnp.float32), jnp.zeros((3, 6, A)), jnp.zeros((3, 5, A)),
                   jnp.ones((3, 5)))


TINY = ("frames=40", "parallel_envs=2", "bc_steps=2", "bc_batch=4", "seed_frames=20", "ddpg.hidden=16",
        "rot_batch=4", "bc_object_frames=4")


@pytest.mark.parametrize("method", ["rot", "rdac", "irl"])
def test_the_methods_programs_trace_with_the_shapes_they_promise(peg_env, peg_demos, method):
    """The whole program (phase 1, rounds, evaluation) traced, not compiled: every piece fits."""
    from experiments import common
    from fish_jax.recipes import make_config
    from fish_jax.train import make_train, method_overrides
    tiny = [o for o in TINY if not (method == "irl" and o.startswith("bc_steps="))]  # irl's own: bc_steps=0
    cfg = make_config("fish", common.task_facts(peg_env), method_overrides(method) + tiny)
    cfg = cfg.replace(method=method)
    program = make_train(*common.train_inputs(peg_env, peg_demos, cfg), cfg)
    carry, metrics = jax.eval_shape(program.train, jax.random.PRNGKey(0))
    assert metrics["rounds"]["eval_success"].shape == (1,)  # 40 frames = one round of 2 x 20
    frames = carry.replay.frames
    assert frames.shape == (2, 21, 84, 84, 3) and frames.dtype == jnp.uint8
    assert set(carry.agent.actor) == {"encoder", "head"}
    assert (jax.tree.leaves(carry.agent.disc) != []) == (method == "rdac")
    assert metrics["bc_losses"].shape == ((0,) if method == "irl" else (2,))


def test_the_methods_bad_configs_are_refused(peg_env, peg_demos):
    from experiments import common
    from fish_jax.recipes import make_config
    from fish_jax.train import ConfigError, make_train
    base = make_config("fish", common.task_facts(peg_env), list(TINY))
    cases = {"schedule": (base.replace(method="rot", schedule="interleaved"), "rounds schedule only"),
             "irl": (base.replace(method="irl"), "bc_steps must be 0"),
             "identity": (base.replace(method="rot", encoder="identity", ot_features="z", agent_features="z",
                                       bc_object_weight=0.0, bc_equivariance_weight=0.0, bc_aux_weight=0.0), "no BC encoder")}
    for name, (cfg, message) in cases.items():
        with pytest.raises(ConfigError, match=message):
            make_train(*common.train_inputs(peg_env, peg_demos, cfg), cfg)
