"""Phase-1 base policies as pure functions: open-loop replay, VINN (kNN-LWR), BC.

All take encoder features, never privileged state.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def openloop_action(demo_actions: jax.Array, t: jax.Array) -> jax.Array:
    """demo_actions [T, A] at step t, clamped to the last action."""
    return demo_actions[jnp.clip(t, 0, demo_actions.shape[0] - 1)]


def nearest_demo(first_frame_feat: jax.Array, demo_feats: jax.Array) -> jax.Array:
    """Index of the demo whose first frame is nearest (Euclidean, encoder space); demo_feats [N, T+1, D]."""
    return jnp.argmin(jnp.sum((demo_feats[:, 0] - first_frame_feat) ** 2, -1))


def knn_lwr(query: jax.Array, keys: jax.Array, values: jax.Array, k: int) -> jax.Array:
    """kNN with locally weighted regression: softmax(-distance) over the k nearest keys.

    query [D], keys [M, D], values [M, A] -> action [A].  Euclidean distance.
    """
    d = jnp.sqrt(jnp.maximum(jnp.sum((keys - query) ** 2, -1), 0.0))
    neg, idx = jax.lax.top_k(-d, k)
    w = jax.nn.softmax(neg)
    return w @ values[idx]


def demo_keys_values(demo_feats: jax.Array, demo_actions: jax.Array):
    """Flatten demos into VINN keys [N*T, D] (frames o_0..o_{T-1}) and values [N*T, A]."""
    n, t, a = demo_actions.shape
    return demo_feats[:, :t].reshape(n * t, -1), demo_actions.reshape(n * t, a)
