"""Residual DDPG on a 2-D point mass whose base policy aims at the wrong point."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax import ddpg
from fish_jax.replay import Batch, replay_add, replay_init, replay_sample

T, P, STEP = 10, 16, 0.2
BIAS = jnp.array([0.3, -0.25])  # the base policy heads for goal + BIAS
CFG = ddpg.DDPGConfig(offset_scale=0.5, hidden=128, batch_size=128, actor_tile=4, critic_tile=4,
                      critic_warmup=100, actor_lr=1e-4, critic_lr=3e-4)
MASK = jnp.ones(2)
FEAT = 4


def feats(pos):
    return jnp.concatenate([pos, pos ** 2], -1)


def base(pos):
    return jnp.clip((BIAS - pos) / (3 * STEP), -1, 1)


def oracle_return(starts):
    """A hand-written residual for reference: the base policy aimed at the true goal."""
    pos, total = starts, 0.0
    for _ in range(T):
        pos = pos + STEP * jnp.clip(-pos / (3 * STEP), -1, 1)
        total = total - jnp.linalg.norm(pos, axis=-1)
    return total.mean()


def episode(agent, starts, rng):
    """Roll P episodes; rng None = deterministic. Returns (z [P,T+1,F], a_b [P,T+1,A], a_r [P,T,A], r [P,T])."""
    def step(pos, key):
        z, a_b = feats(pos), base(pos)
        a_r, a = ddpg.act(CFG, agent.actor, z, a_b, MASK, key)
        new = jnp.clip(pos + STEP * a, -2, 2)
        return new, (z, a_b, a_r, -jnp.linalg.norm(new, axis=-1))

    keys = [None] * T if rng is None else list(jax.random.split(rng, T))
    pos, out = starts, []
    for k in keys:  # T is tiny and static
        pos, o = step(pos, k)
        out.append(o)
    z, a_b, a_r, r = (jnp.stack(x, 1) for x in zip(*out))
    z = jnp.concatenate([z, feats(pos)[:, None]], 1)
    a_b = jnp.concatenate([a_b, base(pos)[:, None]], 1)
    return z, a_b, a_r, r


def make_train(rounds=30, updates_per_round=80):
    eval_starts = jnp.stack(jnp.meshgrid(jnp.linspace(-0.5, 0.5, 4), jnp.linspace(-0.5, 0.5, 4)), -1).reshape(-1, 2)

    def train(rng):
        k0, rng = jax.random.split(rng)
        agent = ddpg.agent_init(k0, CFG, FEAT, 2)
        buf = replay_init(rounds * P, T, FEAT, 2)

        def one_round(carry, key):
            agent, buf = carry
            k1, k2, k3 = jax.random.split(key, 3)
            starts = jax.random.uniform(k1, (P, 2), minval=-0.6, maxval=0.6)
            buf = replay_add(buf, *episode(agent, starts, k2))

            def upd(agent, k):
                ka, kb = jax.random.split(k)
                batch = replay_sample(buf, ka, CFG.batch_size, CFG.n_step, CFG.gamma)
                return ddpg.update(CFG, agent, batch, MASK, kb)

            agent, m = jax.lax.scan(upd, agent, jax.random.split(k3, updates_per_round))
            ret = episode(agent, eval_starts, None)[3].sum(1).mean()
            return (agent, buf), (ret, m["critic_loss"][-1])

        initial = episode(agent, eval_starts, None)[3].sum(1).mean()
        (agent, _), (rets, losses) = jax.lax.scan(one_round, (agent, buf), jax.random.split(rng, rounds))
        return initial, rets, losses, oracle_return(eval_starts)

    return train


@pytest.fixture(scope="module")
def trained():
    return jax.jit(make_train())(jax.random.PRNGKey(0))


def test_residual_lifts_the_return(trained):
    initial, rets, losses, oracle = (np.asarray(x) for x in trained)
    # Untrained actor (offsets start near 0) vs after 2400 updates, against the hand-written residual
    # (measured: about 98% of the gap closed; at least half must be).
    final = float(rets[-3:].mean())
    assert np.isfinite(losses).all()
    closed = (final - float(initial)) / (float(oracle) - float(initial))
    assert closed > 0.5, (float(initial), float(oracle), rets)


def test_vmapped_update_equals_separate_calls():
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    agents = jax.vmap(lambda k: ddpg.agent_init(k, CFG, FEAT, 2))(keys)
    buf = replay_init(8, T, FEAT, 2)
    buf = replay_add(buf, *episode(jax.tree.map(lambda x: x[0], agents), jnp.zeros((P, 2)) + 0.5,
                                   jax.random.PRNGKey(2)))
    batch = replay_sample(buf, jax.random.PRNGKey(3), CFG.batch_size, CFG.n_step, CFG.gamma)
    cfg = CFG.replace(critic_warmup=0)
    upd = jax.jit(lambda a, k: ddpg.update(cfg, a, batch, MASK, k))
    batched, _ = jax.jit(jax.vmap(lambda a, k: ddpg.update(cfg, a, batch, MASK, k)))(agents, keys)
    for i in range(4):
        single, _ = upd(jax.tree.map(lambda x: x[i], agents), keys[i])
        for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(jax.tree.map(lambda x: x[i], batched))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("rho", [0.0, 0.9])
def test_correlated_noise_has_unit_variance_and_lag_one_correlation(rho):
    def chain(key):
        k0, ks = jax.random.split(key)
        eps0 = jax.random.normal(k0, (2000,))
        step = lambda e, k: (ddpg.correlated_noise(k, e, rho),) * 2
        return jax.lax.scan(step, eps0, jax.random.split(ks, 40))[1]  # [40, 2000]

    e = np.asarray(jax.jit(chain)(jax.random.PRNGKey(0)))
    assert abs(e.var() - 1.0) < 0.05
    lag1 = np.mean(e[1:] * e[:-1]) / np.mean(e * e)
    assert abs(lag1 - rho) < 0.03, lag1


def _bandit_batch(rng, n=256):
    """One-step transitions (discount 0): reward -(a_r - 0.5)^2 on the first action axis, so
    an offset of 0.5 beats the base action (a_r = 0) everywhere."""
    kz, ka = jax.random.split(rng)
    a_r = jax.random.uniform(ka, (n, 2), minval=-1, maxval=1)
    z = jax.random.normal(kz, (n, FEAT))
    zeros = jnp.zeros((n, 2))
    return Batch(z=z, a_b=zeros, a_r=a_r, reward=-(a_r[:, 0] - 0.5) ** 2, discount=jnp.zeros(n),
                 next_z=z, next_a_b=zeros)


def test_the_soft_q_filter_is_the_fraction_where_the_base_action_rates_higher_and_lets_a_useful_offset_through():
    cfg = CFG.replace(critic_warmup=0, actor_lr=1e-3, critic_lr=1e-3, offset_reg=0.03)
    batch = _bandit_batch(jax.random.PRNGKey(0))
    state = ddpg.agent_init(jax.random.PRNGKey(1), cfg, FEAT, 2)
    run = jax.jit(lambda s, keys: jax.lax.scan(lambda s, k: ddpg.update(cfg, s, batch, MASK, k), s, keys))
    state, m = run(state, jax.random.split(jax.random.PRNGKey(2), 600))
    # the filter by hand, for one more update: the critic it reads is the updated one
    rng = jax.random.PRNGKey(3)
    new, m1 = jax.jit(lambda s: ddpg.update(cfg, s, batch, MASK, rng))(state)
    actor, critic = ddpg.networks(cfg, 2)
    mu = actor.apply(state.actor, batch.z, batch.a_b)
    a_r = jnp.clip(mu + ddpg.explore_noise(jax.random.split(rng)[1], mu.shape, cfg.std, cfg.std_clip), -1, 1) * MASK
    q = jnp.minimum(*critic.apply(new.critic, batch.z, batch.a_b, a_r))
    q_base = jnp.minimum(*critic.apply(new.critic, batch.z, batch.a_b, jnp.zeros_like(a_r)))
    np.testing.assert_allclose(float(m1["q_filter"]), float(jnp.mean(q_base > q)), atol=1e-6)
    assert float(m["q_filter"][:20].mean()) > 0.05  # early on the base rated higher often: the regulariser acted
    # the offset that helps survives the regulariser: the filter has let go of it
    assert abs(float(mu[:, 0].mean()) - 0.5) < 0.15 and float(m["q_filter"][-50:].mean()) < 0.3, (
        float(mu[:, 0].mean()), m["q_filter"][-50:])
    assert float(jax.jit(lambda s: ddpg.update(CFG.replace(critic_warmup=0), s, batch, MASK, rng))(state)[1]["q_filter"]) == 0
