"""Residual n-step DDPG (FISH phase 2): actor (z, a_b) -> offset ⊙ mask, twin-Q critic.

Executed action: clip(a_b + offset_scale * a_r, -1, 1), where a_r is the masked actor
output plus masked, clipped Gaussian noise (what the critic sees).  Critic: clipped
double Q with n-step targets from the replay, soft target update.  Stabilisers against
the early critic driving offsets to the bounds: a small last actor layer, a
critic warm-up (no actor updates for the first `critic_warmup` updates), delayed actor
updates (every `actor_delay` updates, TD3-style) and a separate actor learning rate.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct


@struct.dataclass
class DDPGConfig:
    """Defaults follow the authors' code unless noted; static fields shape the program."""
    offset_scale: float = 0.2
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    tau: float = 0.01
    gamma: float = 0.99
    std: float = 0.1
    std_clip: float = 0.3
    # Exploration noise is AR(1) along the episode: eps_t = rho eps_{t-1} + sqrt(1-rho^2) xi_t
    # (unit marginal variance, scaled by std).  0 is the paper's i.i.d. noise; near 1 the
    # offset noise persists, so with delta-position actions it moves the end effector by
    # centimetres instead of a random walk of millimetres.
    noise_corr: float = 0.0
    critic_warmup: int = 0
    actor_delay: int = 1
    hidden: int = struct.field(pytree_node=False, default=1024)
    n_step: int = struct.field(pytree_node=False, default=3)
    batch_size: int = struct.field(pytree_node=False, default=256)
    # a_b (and a_r) repeated this often in the networks' inputs, for 512-d features;
    # fish_jax.train.make_train scales both with its feature width.
    actor_tile: int = struct.field(pytree_node=False, default=100)
    critic_tile: int = struct.field(pytree_node=False, default=50)
    use_base_action: bool = struct.field(pytree_node=False, default=True)
    actor_out_init: float = struct.field(pytree_node=False, default=1e-3)
    # Offset regularisation by the soft Q-filter (the paper's Table 3; 0 = off, FISH's
    # default): the actor loss -(1 - lam) Q(s, a_r) + lam * weight * |mu(s)|^2 / (2 std^2),
    # lam the batch fraction where the critic rates the base action (a_r = 0) above the
    # actor's. The second term is the negative log-likelihood of a zero offset under the
    # actor's Gaussian, as ROT's BC term is of the demo action (the authors' weight: 0.03).
    offset_reg: float = struct.field(pytree_node=False, default=0.0)


def _mlp(x, hidden, out, out_init=None):
    x = nn.relu(nn.Dense(hidden)(x))
    x = nn.relu(nn.Dense(hidden)(x))
    init = nn.initializers.lecun_normal() if out_init is None else nn.initializers.uniform(out_init)
    return nn.Dense(out, kernel_init=init)(x)


class Actor(nn.Module):
    action_dim: int
    hidden: int = 1024
    tile: int = 100
    use_base_action: bool = True
    out_init: float = 1e-3

    @nn.compact
    def __call__(self, z, a_b):
        x = jnp.concatenate([z, jnp.tile(a_b, self.tile)], -1) if self.use_base_action else z
        return jnp.tanh(_mlp(x, self.hidden, self.action_dim, self.out_init))


class Critic(nn.Module):
    hidden: int = 1024
    tile: int = 50
    use_base_action: bool = True

    @nn.compact
    def __call__(self, z, a_b, a_r):
        parts = [z, jnp.tile(a_b, self.tile)] if self.use_base_action else [z]
        x = jnp.concatenate(parts + [jnp.tile(a_r, self.tile)], -1)
        return _mlp(x, self.hidden, 1)[..., 0], _mlp(x, self.hidden, 1)[..., 0]


class AgentState(NamedTuple):
    actor: Any
    critic: Any
    critic_target: Any
    actor_opt: Any
    critic_opt: Any
    updates: jax.Array
    encoder: Any = None  # an encoder trained through the critic's loss (update's `features`), or None
    encoder_opt: Any = None


def networks(config: DDPGConfig, action_dim: int):
    actor = Actor(action_dim, config.hidden, config.actor_tile, config.use_base_action, config.actor_out_init)
    critic = Critic(config.hidden, config.critic_tile, config.use_base_action)
    return actor, critic


def _scale_by_adam(b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8) -> optax.GradientTransformation:
    """`optax.scale_by_adam` (same state, same arithmetic on one device) with its bias
    corrections written as products with reciprocals. XLA:CPU's simplifier makes those
    products of optax's quotients on one device but left some quotients on a multi-device
    mesh; written out, the updates are bitwise the same on any number of devices."""
    def update(updates, state, params=None):
        del params
        mu = optax.tree.update_moment(updates, state.mu, b1, 1)
        nu = optax.tree.update_moment_per_elem_norm(updates, state.nu, b2, 2)
        count = optax.safe_increment(state.count)
        inv_mu, inv_nu = 1 / (1 - b1 ** count), 1 / (1 - b2 ** count)
        step = jax.tree.map(lambda m, v: (m * inv_mu) / (jnp.sqrt(v * inv_nu) + eps), mu, nu)
        return step, optax.ScaleByAdamState(count=count, mu=mu, nu=nu)
    return optax.GradientTransformation(optax.scale_by_adam(b1, b2, eps).init, update)


def adam(lr) -> optax.GradientTransformation:
    """Adam at learning rate `lr`, bitwise the same on any number of devices (`_scale_by_adam`)."""
    return optax.chain(_scale_by_adam(), optax.scale_by_learning_rate(lr))


def _optimizers(config: DDPGConfig):
    # learning rates are traced leaves, so a sweep over them can be a vmap
    return adam(config.actor_lr), adam(config.critic_lr)


def agent_init(rng, config: DDPGConfig, feat_dim: int, action_dim: int, encoder=None) -> AgentState:
    """Fresh actor and critic on `feat_dim`-d features; `encoder`: parameters to train through
    the critic's loss (at the critic's learning rate), or None."""
    actor, critic = networks(config, action_dim)
    ka, kc = jax.random.split(rng)
    z, a = jnp.zeros((1, feat_dim)), jnp.zeros((1, action_dim))
    pa, pc = actor.init(ka, z, a), critic.init(kc, z, a, a)
    opt_a, opt_c = _optimizers(config)
    enc_opt = None if encoder is None else opt_c.init(encoder)
    return AgentState(pa, pc, pc, opt_a.init(pa), opt_c.init(pc), jnp.zeros((), jnp.int32), encoder, enc_opt)


def clipped_noise(eps, std, clip):
    """Unit-variance noise eps scaled by std and clipped to [-clip, clip]."""
    return jnp.clip(std * eps, -clip, clip)


def explore_noise(rng, shape, std, clip):
    return clipped_noise(jax.random.normal(rng, shape), std, clip)


def correlated_noise(rng, prev_eps, rho):
    """Next state of unit-variance AR(1) noise (rho = 0: i.i.d. normal draws)."""
    return rho * prev_eps + jnp.sqrt(1.0 - rho ** 2) * jax.random.normal(rng, prev_eps.shape)


def act(config: DDPGConfig, actor_params, z, a_b, mask, rng=None, std=None, eps=None):
    """(a_r, executed action).  rng=None gives the deterministic (evaluation) policy.

    eps (unit-variance noise of a_r's shape) replaces the i.i.d. draw from rng when given,
    e.g. the state of `correlated_noise` along an episode.
    """
    actor, _ = networks(config, a_b.shape[-1])
    a_r = actor.apply(actor_params, z, a_b)
    if rng is not None or eps is not None:
        s = config.std if std is None else std
        if eps is None:
            eps = jax.random.normal(rng, a_r.shape)
        a_r = jnp.clip(a_r + clipped_noise(eps, s, config.std_clip), -1.0, 1.0)
    a_r = a_r * mask
    return a_r, jnp.clip(a_b + config.offset_scale * a_r, -1.0, 1.0)


def update(config: DDPGConfig, state: AgentState, batch, mask, rng, features=None):
    """One critic update, one (gated) actor update and a soft target update; returns (state, metrics).

    `features`: None (the agent reads `batch.z` and `batch.next_z`), or, for an agent with an
    encoder, `features(encoder_params, next: bool, rng) -> [B, F]`, the batch's frames (or the
    next frames) through it.  The encoder then trains through the critic's loss; the target
    and the actor read its features detached, as in DrQ-v2."""
    actor, critic = networks(config, batch.a_b.shape[-1])
    opt_a, opt_c = _optimizers(config)
    k1, k2 = jax.random.split(rng)
    z, next_z = batch.z, batch.next_z
    if features is not None:
        k_obs, k_next = jax.random.split(jax.random.fold_in(rng, 1))
        next_z = jax.lax.stop_gradient(features(state.encoder, True, k_next))

    next_a_r = actor.apply(state.actor, next_z, batch.next_a_b)
    next_a_r = jnp.clip(next_a_r + explore_noise(k1, next_a_r.shape, config.std, config.std_clip), -1, 1) * mask
    tq1, tq2 = critic.apply(state.critic_target, next_z, batch.next_a_b, next_a_r)
    target = jax.lax.stop_gradient(batch.reward + batch.discount * jnp.minimum(tq1, tq2))

    def critic_loss(p, z):
        q1, q2 = critic.apply(p, z, batch.a_b, batch.a_r)
        return jnp.mean((q1 - target) ** 2) + jnp.mean((q2 - target) ** 2), q1

    encoder, encoder_opt = state.encoder, state.encoder_opt
    if features is None:
        (c_loss, q1), gc = jax.value_and_grad(critic_loss, has_aux=True)(state.critic, z)
    else:
        def with_encoder(p):
            zs = features(p[1], False, k_obs)
            c, q1 = critic_loss(p[0], zs)
            return c, (q1, zs)

        (c_loss, (q1, z)), (gc, ge) = jax.value_and_grad(with_encoder, has_aux=True)((state.critic, encoder))
        z = jax.lax.stop_gradient(z)
        upd, encoder_opt = opt_c.update(ge, encoder_opt, encoder)
        encoder = optax.apply_updates(encoder, upd)
    upd, critic_opt = opt_c.update(gc, state.critic_opt, state.critic)
    critic_params = optax.apply_updates(state.critic, upd)

    def actor_loss(p):
        mu = actor.apply(p, z, batch.a_b)
        a_r = jnp.clip(mu + explore_noise(k2, mu.shape, config.std, config.std_clip), -1, 1) * mask
        q = jnp.minimum(*critic.apply(critic_params, z, batch.a_b, a_r))
        if config.offset_reg <= 0:
            return -jnp.mean(q), jnp.zeros(())
        q_base = jnp.minimum(*critic.apply(critic_params, z, batch.a_b, jnp.zeros_like(a_r)))
        lam = jax.lax.stop_gradient(jnp.mean(q_base > q))
        nll_zero = jnp.mean(jnp.sum((mu * mask) ** 2, -1)) / (2 * jnp.maximum(config.std, 1e-3) ** 2)
        return -(1 - lam) * jnp.mean(q) + lam * config.offset_reg * nll_zero, lam

    (a_loss, q_filter), ga = jax.value_and_grad(actor_loss, has_aux=True)(state.actor)
    upd, actor_opt_new = opt_a.update(ga, state.actor_opt, state.actor)
    actor_new = optax.apply_updates(state.actor, upd)
    do_actor = (state.updates >= config.critic_warmup) & (state.updates % config.actor_delay == 0)
    pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(do_actor, a, b), new, old)
    target_params = jax.tree.map(lambda t, p: (1 - config.tau) * t + config.tau * p,
                                 state.critic_target, critic_params)
    new_state = AgentState(pick(actor_new, state.actor), critic_params, target_params,
                           pick(actor_opt_new, state.actor_opt), critic_opt, state.updates + 1,
                           encoder, encoder_opt)
    metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q": jnp.mean(q1), "target_q": jnp.mean(target),
               "q_filter": q_filter}
    return new_state, metrics
