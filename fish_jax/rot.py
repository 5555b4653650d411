"""ROT's agent, the paper's baseline: the whole BC policy fine-tuned online by n-step DDPG.

The acting policy is phase 1's BC model (encoder + BC head; `irl`: its random
initialisation) over the full action space: no base, no mask.  As in DrQ-v2, on which the
authors' ROT is built, the encoder trains through the critic's loss, the actor sees the
features detached, and the critic's target reads the online encoder.  The reward stays
with phase 1's frozen encoder (`fish_jax.train`: OT, or RDAC's discriminator below).

Actor loss, ROT's soft Q-filter on a BC term:
    -(1 - lam) Q(s, pi(s)) + lam * bc_weight * |pi(s_demo) - a_demo|^2 / (2 * std^2)
with lam the batch fraction where the critic rates the frozen BC policy's action above the
actor's (the second term is -log pi(a_demo | s_demo) for a Gaussian of width `std`, up to
a constant).  bc_weight 0 leaves plain DDPG (IRL from scratch).

RDAC's discriminator (DAC): an MLP on the frozen encoder's features, demo frames labelled
1 and replay frames 0, binary cross-entropy plus a gradient penalty
`penalty * (|grad D(x)| - 1)^2` on random interpolates; its reward is
log D - log(1 - D), the logit, updated with every DDPG update.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from fish_jax import ddpg
from fish_jax.bc import BCPolicy
from fish_jax.encoder import random_shift
from fish_jax.replay import Batch

__all__ = ["RotConfig", "RotAgent", "Discriminator", "encode", "head_action", "agent_init", "act", "update", "discriminator_reward",
           "discriminator_loss"]


@struct.dataclass
class RotConfig:
    """The DDPG settings (hidden width, learning rates, n-step, batch, warm-up, actor delay,
    the critic's action tiling) and ROT's own: exploration noise on the full action, the
    BC term's weight and width, the replay frames' random shift, RDAC's discriminator."""
    ddpg: ddpg.DDPGConfig = ddpg.DDPGConfig()
    std: float = 0.1  # exploration and target-smoothing noise on the action (the authors')
    std_clip: float = 0.3
    bc_weight: float = struct.field(pytree_node=False, default=0.03)  # ROT's alpha; 0: no BC term, not built
    bc_std: float = 0.1  # the width of the Gaussian the BC term's log-likelihood is of
    pad: int = struct.field(pytree_node=False, default=4)
    discriminator: bool = struct.field(pytree_node=False, default=False)  # RDAC
    disc_penalty: float = 10.0
    disc_lr: float = 1e-4


class RotAgent(NamedTuple):
    actor: Any  # {"encoder", "head"}: the acting policy (BCPolicy's subtrees)
    critic: Any
    critic_target: Any
    actor_opt: Any  # Adam over actor["head"]
    critic_opt: Any  # Adam over (actor["encoder"], critic): the encoder trains through the critic
    disc: Any  # RDAC's discriminator ({} without)
    disc_opt: Any
    updates: jax.Array


class Discriminator(nn.Module):
    """DAC's discriminator: features -> logit (MLP of two hidden layers)."""
    hidden: int = 1024

    @nn.compact
    def __call__(self, z):
        z = nn.relu(nn.Dense(self.hidden)(z))
        z = nn.relu(nn.Dense(self.hidden)(z))
        return nn.Dense(1)(z)[..., 0]


def _critic(config: RotConfig) -> ddpg.Critic:
    return ddpg.Critic(config.ddpg.hidden, config.ddpg.critic_tile, use_base_action=False)


def encode(model: BCPolicy, encoder_params, obs):
    """uint8 frames [B, H, W, C] -> features [B, D] with the policy's encoder."""
    return model.apply({"params": {"encoder": encoder_params}}, obs, method=BCPolicy.encode)


def head_action(model: BCPolicy, head_params, z):
    """The BC head's action (tanh) from features."""
    return model.apply({"params": {"head": head_params}}, z, method=BCPolicy.act_from_features)


def agent_init(rng, config: RotConfig, model: BCPolicy, bc_params, feat_dim: int, disc_dim: int) -> RotAgent:
    """The agent from phase 1's BC parameters: the actor is a copy of the BC policy, the
    critic (and RDAC's discriminator on `disc_dim`-d features) fresh."""
    kc, kd = jax.random.split(rng)
    action_dim = model.action_dim
    params = bc_params["params"]
    actor = {"encoder": params["encoder"], "head": params["head"]}
    critic = _critic(config).init(kc, jnp.zeros((1, feat_dim)), jnp.zeros((1, 0)), jnp.zeros((1, action_dim)))
    opt_a, opt_c = ddpg.adam(config.ddpg.actor_lr), ddpg.adam(config.ddpg.critic_lr)
    disc, disc_opt = {}, {}
    if config.discriminator:
        disc = Discriminator(config.ddpg.hidden).init(kd, jnp.zeros((1, disc_dim)))
        disc_opt = ddpg.adam(config.disc_lr).init(disc)
    return RotAgent(actor, critic, critic, opt_a.init(actor["head"]), opt_c.init((actor["encoder"], critic)),
                    disc, disc_opt, jnp.zeros((), jnp.int32))


def act(config: RotConfig, model: BCPolicy, actor_params, obs, eps=None):
    """The executed action for frames `obs` [B, H, W, C]; `eps` (unit normal, the action's
    shape) adds clipped exploration noise, None gives the deterministic policy."""
    a = head_action(model, actor_params["head"], encode(model, actor_params["encoder"], obs))
    if eps is None:
        return a
    return jnp.clip(a + ddpg.clipped_noise(eps, config.std, config.std_clip), -1.0, 1.0)


def discriminator_reward(disc_params, config: RotConfig, z):
    """RDAC's reward log D - log(1 - D) (the logit) of features z [..., D]."""
    return Discriminator(config.ddpg.hidden).apply(disc_params, z)


def discriminator_loss(disc_params, config: RotConfig, agent_z, demo_z, rng):
    """Binary cross-entropy (demo frames 1, the agent's 0) plus the gradient penalty on
    interpolates between the two batches (same size)."""
    d = lambda z: Discriminator(config.ddpg.hidden).apply(disc_params, z)
    bce = jnp.mean(jax.nn.softplus(d(agent_z))) + jnp.mean(jax.nn.softplus(-d(demo_z)))
    mix = jax.random.uniform(rng, (agent_z.shape[0], 1))
    between = mix * demo_z + (1 - mix) * agent_z
    grads = jax.vmap(jax.grad(lambda z: d(z[None])[0]))(between)
    penalty = jnp.mean((jnp.sqrt(jnp.sum(grads ** 2, -1) + 1e-12) - 1) ** 2)
    return bce + config.disc_penalty * penalty


def update(config: RotConfig, model: BCPolicy, agent: RotAgent, batch: Batch, demo_obs, demo_actions, rng,
           demo_z=None):
    """One critic (and encoder) update, one gated actor update, a soft target update and, for
    RDAC, one discriminator update -> (agent, metrics).

    `batch`: the replay's, with frames (`obs`, `next_obs`), the executed actions as `a_r`,
    the frozen BC policy's actions as `a_b` (the Q-filter's reference) and, for RDAC, the
    frozen encoder's features as `z`; `demo_obs` [B, H, W, C] / `demo_actions` [B, A]:
    demo pairs for the BC term; `demo_z` [B, D]: demo frames' frozen features (RDAC)."""
    dc = config.ddpg
    critic = _critic(config)
    opt_a, opt_c = ddpg.adam(dc.actor_lr), ddpg.adam(dc.critic_lr)
    k_obs, k_next, k_demo, k_target, k_actor, k_disc = jax.random.split(rng, 6)
    no_base = jnp.zeros(batch.a_r.shape[:-1] + (0,))
    enc_params, head_params = agent.actor["encoder"], agent.actor["head"]
    obs = random_shift(k_obs, batch.obs, config.pad)
    next_z = jax.lax.stop_gradient(encode(model, enc_params, random_shift(k_next, batch.next_obs, config.pad)))

    next_a = head_action(model, head_params, next_z)
    next_a = jnp.clip(next_a + ddpg.explore_noise(k_target, next_a.shape, config.std, config.std_clip), -1, 1)
    tq1, tq2 = critic.apply(agent.critic_target, next_z, no_base, next_a)
    target = jax.lax.stop_gradient(batch.reward + batch.discount * jnp.minimum(tq1, tq2))

    def critic_loss(p):
        z = encode(model, p[0], obs)
        q1, q2 = critic.apply(p[1], z, no_base, batch.a_r)
        return jnp.mean((q1 - target) ** 2) + jnp.mean((q2 - target) ** 2), (z, q1)

    (c_loss, (z, q1)), g = jax.value_and_grad(critic_loss, has_aux=True)((enc_params, agent.critic))
    upd, critic_opt = opt_c.update(g, agent.critic_opt, (enc_params, agent.critic))
    enc_new, critic_params = optax.apply_updates((enc_params, agent.critic), upd)
    z = jax.lax.stop_gradient(z)  # the actor reads the features detached (DrQ-v2)

    use_bc = config.bc_weight > 0  # static: IRL from scratch builds no BC branch
    if use_bc:
        z_demo = jax.lax.stop_gradient(encode(model, enc_params, random_shift(k_demo, demo_obs, config.pad)))

    def actor_loss(h):
        mu = head_action(model, h, z)
        a = jnp.clip(mu + ddpg.explore_noise(k_actor, mu.shape, config.std, config.std_clip), -1, 1)
        q = jnp.minimum(*critic.apply(critic_params, z, no_base, a))
        if not use_bc:
            return -jnp.mean(q), jnp.zeros(())
        q_bc = jnp.minimum(*critic.apply(critic_params, z, no_base, batch.a_b))
        lam = jax.lax.stop_gradient(jnp.mean(q_bc > q))
        nll = jnp.mean(jnp.sum((head_action(model, h, z_demo) - demo_actions) ** 2, -1)) / (2 * config.bc_std ** 2)
        return -(1 - lam) * jnp.mean(q) + lam * config.bc_weight * nll, lam

    (a_loss, q_filter), ga = jax.value_and_grad(actor_loss, has_aux=True)(head_params)
    upd, actor_opt_new = opt_a.update(ga, agent.actor_opt, head_params)
    head_new = optax.apply_updates(head_params, upd)
    do_actor = (agent.updates >= dc.critic_warmup) & (agent.updates % dc.actor_delay == 0)
    pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(do_actor, a, b), new, old)
    target_params = jax.tree.map(lambda t, p: (1 - dc.tau) * t + dc.tau * p, agent.critic_target, critic_params)

    disc, disc_opt, d_loss = agent.disc, agent.disc_opt, jnp.zeros(())
    if config.discriminator:
        d_loss, gd = jax.value_and_grad(discriminator_loss)(agent.disc, config, batch.z, demo_z, k_disc)
        upd, disc_opt = ddpg.adam(config.disc_lr).update(gd, agent.disc_opt, agent.disc)
        disc = optax.apply_updates(agent.disc, upd)

    new = RotAgent({"encoder": enc_new, "head": pick(head_new, head_params)}, critic_params, target_params,
                   pick(actor_opt_new, agent.actor_opt), critic_opt, disc, disc_opt, agent.updates + 1)
    metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q": jnp.mean(q1), "target_q": jnp.mean(target),
               "q_filter": q_filter, "disc_loss": d_loss}
    return new, metrics
