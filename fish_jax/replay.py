"""Episode-structured replay buffer as a pytree, with n-step sampling inside episodes.

Why our own buffer rather than flashbax: every FISH episode has the same length T, so
storing whole episodes ([capacity, T+1, ...]) makes "an n-step window never crosses an
episode end" true by construction, and the sampled window is truncated at the episode's
last frame (a time limit: bootstrap from it).  flashbax's trajectory buffer samples
windows along time without knowing where episodes end.

Stored per episode: features z [T+1, D] of frames o_0..o_T, base actions a_b [T+1, A]
(evaluated at every frame, the last included), residuals a_r [T, A] and rewards r [T]
(r_t credited to the action at o_t, computed on o_{t+1}); for an agent that trains its
encoder online (fish_jax.rot, FISH with `finetune_encoder`), the frames themselves too
(uint8 [T+1, H, W, C]) and the episode's nearest demo, and samples carry their steps.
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
    frames: jax.Array | None = None  # uint8 [E, T+1, H, W, C], or None (features only)
    demo_idx: jax.Array | None = None  # int32 [E], each episode's nearest demo (with frames)


class Batch(NamedTuple):
    z: jax.Array
    a_b: jax.Array
    a_r: jax.Array
    reward: jax.Array  # n-step discounted sum (scaled)
    discount: jax.Array  # gamma ** m, m = steps actually summed
    next_z: jax.Array
    next_a_b: jax.Array
    obs: jax.Array | None = None  # the frames at z and next_z (a replay with frames)
    next_obs: jax.Array | None = None
    t: jax.Array | None = None  # the steps of z and next_z in their episode, and its demo (with frames)
    next_t: jax.Array | None = None
    demo_idx: jax.Array | None = None


def replay_init(capacity_episodes: int, episode_length: int, feat_dim: int, action_dim: int,
                frame_shape: tuple | None = None) -> Replay:
    """An empty replay; `frame_shape` (H, W, C) stores each episode's uint8 frames too."""
    e, t = capacity_episodes, episode_length
    frames = None if frame_shape is None else jnp.zeros((e, t + 1) + tuple(frame_shape), jnp.uint8)
    demo_idx = None if frame_shape is None else jnp.zeros((e,), jnp.int32)
    return Replay(feats=jnp.zeros((e, t + 1, feat_dim)), base=jnp.zeros((e, t + 1, action_dim)),
                  residual=jnp.zeros((e, t, action_dim)), reward=jnp.zeros((e, t)),
                  insert=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32), frames=frames,
                  demo_idx=demo_idx)


def replay_add(buf: Replay, feats, base, residual, reward, frames=None, demo_idx=None) -> Replay:
    """Add a batch of P whole episodes (leading axis P), overwriting the oldest when full;
    `frames` [P, T+1, H, W, C] goes with them in a replay made with a frame shape, and
    `demo_idx` [P] (default 0) with them: what a view of re-encoded frames may compare with."""
    cap = buf.feats.shape[0]
    p = feats.shape[0]
    if (frames is None) != (buf.frames is None):
        raise ValueError("frames must be given exactly when the replay stores them (replay_init's frame_shape)")
    slots = (buf.insert + jnp.arange(p)) % cap
    return Replay(feats=buf.feats.at[slots].set(feats), base=buf.base.at[slots].set(base),
                  residual=buf.residual.at[slots].set(residual), reward=buf.reward.at[slots].set(reward),
                  insert=(buf.insert + p) % cap, size=jnp.minimum(buf.size + p, cap),
                  frames=None if frames is None else buf.frames.at[slots].set(frames),
                  demo_idx=None if frames is None else buf.demo_idx.at[slots].set(
                      jnp.zeros((p,), jnp.int32) if demo_idx is None else demo_idx))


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
    frames = buf.frames
    return Batch(z=buf.feats[ep, t], a_b=buf.base[ep, t], a_r=buf.residual[ep, t],
                 reward=ret * reward_scale, discount=disc, next_z=buf.feats[ep, nxt],
                 next_a_b=buf.base[ep, nxt], obs=None if frames is None else frames[ep, t],
                 next_obs=None if frames is None else frames[ep, nxt],
                 t=None if frames is None else t, next_t=None if frames is None else nxt,
                 demo_idx=None if frames is None else buf.demo_idx[ep])
