"""Episode-structured replay buffer as a pytree, with n-step sampling inside episodes.

Why our own buffer rather than flashbax: every FISH episode has the same length T, so
storing whole episodes ([capacity, T+1, ...]) makes "an n-step window never crosses an
episode end" true by construction, and the sampled window is truncated at the episode's
last frame (a time limit: bootstrap from it).  flashbax's trajectory buffer samples
windows along time without knowing where episodes end.

Stored per episode: features z [T+1, D] of frames o_0..o_T, base actions a_b [T+1, A]
(evaluated at every frame, the last included), residuals a_r [T, A] and rewards r [T]
(r_t credited to the action at o_t, computed on o_{t+1}).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Replay(NamedTuple):
    feats: jax.Array  # [E, T+1, D]
    base: jax.Array  # [E, T+1, A]
    residual: jax.Array  # [E, T, A]
    reward: jax.Array  # [E, T] unscaled
    insert: jax.Array  # int32 next slot
    size: jax.Array  # int32 episodes stored


class Batch(NamedTuple):
    z: jax.Array
    a_b: jax.Array
    a_r: jax.Array
    reward: jax.Array  # n-step discounted sum (scaled)
    discount: jax.Array  # gamma ** m, m = steps actually summed
    next_z: jax.Array
    next_a_b: jax.Array


def replay_init(capacity_episodes: int, episode_length: int, feat_dim: int, action_dim: int) -> Replay:
    e, t = capacity_episodes, episode_length
    return Replay(feats=jnp.zeros((e, t + 1, feat_dim)), base=jnp.zeros((e, t + 1, action_dim)),
                  residual=jnp.zeros((e, t, action_dim)), reward=jnp.zeros((e, t)),
                  insert=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def replay_add(buf: Replay, feats, base, residual, reward) -> Replay:
    """Add a batch of P whole episodes (leading axis P), overwriting the oldest when full."""
    cap = buf.feats.shape[0]
    p = feats.shape[0]
    slots = (buf.insert + jnp.arange(p)) % cap
    return Replay(feats=buf.feats.at[slots].set(feats), base=buf.base.at[slots].set(base),
                  residual=buf.residual.at[slots].set(residual), reward=buf.reward.at[slots].set(reward),
                  insert=(buf.insert + p) % cap, size=jnp.minimum(buf.size + p, cap))


def nstep_window(rewards: jax.Array, t: jax.Array, n: int, gamma: float):
    """Discounted sum of rewards[t : t+n] truncated at the episode end, and gamma**m, m its length."""
    big_t = rewards.shape[-1]
    ks = jnp.arange(n)
    valid = t + ks < big_t
    r = jnp.where(valid, rewards[jnp.minimum(t + ks, big_t - 1)], 0.0)
    m = jnp.sum(valid)
    return jnp.sum(r * gamma ** ks), gamma ** m, m


def replay_sample(buf: Replay, rng: jax.Array, batch_size: int, n: int, gamma: float,
                  reward_scale: jax.Array = 1.0) -> Batch:
    """Uniform over stored transitions; n-step returns that stop at the episode's end."""
    big_t = buf.reward.shape[1]
    k1, k2 = jax.random.split(rng)
    ep = jax.random.randint(k1, (batch_size,), 0, jnp.maximum(buf.size, 1))
    t = jax.random.randint(k2, (batch_size,), 0, big_t)
    ret, disc, m = jax.vmap(lambda e, s: nstep_window(buf.reward[e], s, n, gamma))(ep, t)
    nxt = t + m
    return Batch(z=buf.feats[ep, t], a_b=buf.base[ep, t], a_r=buf.residual[ep, t],
                 reward=ret * reward_scale, discount=disc, next_z=buf.feats[ep, nxt],
                 next_a_b=buf.base[ep, nxt])
