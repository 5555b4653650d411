"""Play episodes: perturbed replays of the demos whose frames teach the encoder where the robot is.

The robot replays a random demo's actions open loop on a sampled placement, with a
constant per-episode drift and persistent (AR(1)) noise on the guided axes.  Every frame
is labelled with the robot's own past motion, the sum of the actions it executed before
that frame: with delta-position actions, where its end effector was commanded to,
relative to home.  That is proprioception, known to any robot; the placement is never
used as a label.  The frames count against the online budget (ARCHITECTURE.md,
"Play frames").
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def past_motion(actions):
    """Sum of the actions before each frame, [..., T, A] -> [..., T+1, A] (0 at the first frame):
    with delta-position actions, where the end effector was commanded to, relative to home."""
    zero = jnp.zeros_like(actions[..., :1, :])
    return jnp.concatenate([zero, jnp.cumsum(actions, -2)], -2)


def play_actions(rng, demo_actions, guide_mask, drift: float = 0.15, noise_std: float = 0.1,
                 noise_corr: float = 0.9):
    """One episode's actions [T, A]: a random demo's plus a drift ~ U(-drift, drift) per
    guided axis and AR(1) noise of stationary std `noise_std`, clipped to [-1, 1]."""
    n, t, a = demo_actions.shape
    k_demo, k_drift, k_noise = jax.random.split(rng, 3)
    base = demo_actions[jax.random.randint(k_demo, (), 0, n)]
    drift_a = jax.random.uniform(k_drift, (a,), minval=-drift, maxval=drift)
    innov = jax.random.normal(k_noise, (t, a)) * noise_std * jnp.sqrt(1.0 - noise_corr ** 2)

    def ar(prev, e):
        x = noise_corr * prev + e
        return x, x

    first = jax.random.normal(jax.random.fold_in(k_noise, 1), (a,)) * noise_std
    _, noise = jax.lax.scan(ar, first, innov)
    return jnp.clip(base + guide_mask * (drift_a + noise), -1.0, 1.0)


def collect_play(rng, env_fns, demo_actions, episodes: int, **noise):
    """`episodes` play episodes on sampled placements, all in parallel -> (pixels
    uint8[episodes, T+1, H, W, C], past motion [episodes, T+1, A])."""
    t = int(env_fns.episode_length)
    k_place, k_act, k_reset = jax.random.split(rng, 3)
    placements = env_fns.sample_placements(k_place, episodes)
    mask = jnp.asarray(env_fns.guide_mask, jnp.float32)
    actions = jax.vmap(lambda k: play_actions(k, demo_actions, mask, **noise))(jax.random.split(k_act, episodes))

    def episode(key, placement, acts):
        s = env_fns.reset(key, placement)

        def body(s, act):
            return env_fns.step(s, act), env_fns.obs(s)

        s, frames = jax.lax.scan(body, s, acts)
        return jnp.concatenate([frames, env_fns.obs(s)[None]])

    pixels = jax.vmap(episode)(jax.random.split(k_reset, episodes), placements, actions)
    return pixels, past_motion(actions)
