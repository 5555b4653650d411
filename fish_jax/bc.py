"""Phase 1: behaviour cloning of encoder + BC head on the demos (MSE, random shift)."""
from __future__ import annotations

from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from fish_jax.encoder import Encoder, random_shift


class BCHead(nn.Module):
    """MLP on encoder features -> tanh action."""
    action_dim: int
    hidden: int = 1024

    @nn.compact
    def __call__(self, z):
        z = nn.relu(nn.Dense(self.hidden)(z))
        z = nn.relu(nn.Dense(self.hidden)(z))
        return jnp.tanh(nn.Dense(self.action_dim)(z))


class BCPolicy(nn.Module):
    """Encoder followed by the BC head; `encode` gives features only."""
    action_dim: int
    feature_dim: int = 512
    hidden: int = 1024

    def setup(self):
        self.encoder = Encoder(feature_dim=self.feature_dim)
        self.head = BCHead(self.action_dim, self.hidden)

    def __call__(self, obs):
        return self.head(self.encoder(obs))

    def encode(self, obs):
        return self.encoder(obs)

    def act_from_features(self, z):
        return self.head(z)


class BCState(NamedTuple):
    params: dict
    opt_state: optax.OptState
    step: jax.Array


def bc_init(rng, model: BCPolicy, obs_shape, lr: float = 1e-4) -> BCState:
    params = model.init(rng, jnp.zeros((1,) + tuple(obs_shape), jnp.uint8))
    return BCState(params, optax.adam(lr).init(params), jnp.zeros((), jnp.int32))


def bc_loss(params, model: BCPolicy, obs, actions):
    return jnp.mean((model.apply(params, obs) - actions) ** 2)


def bc_update(state: BCState, model: BCPolicy, obs, actions, rng, lr: float = 1e-4, pad: int = 4):
    """One Adam step on a batch with random-shift augmentation; returns (state, loss)."""
    obs = random_shift(rng, obs, pad)
    loss, g = jax.value_and_grad(bc_loss)(state.params, model, obs, actions)
    upd, opt = optax.adam(lr).update(g, state.opt_state, state.params)
    return BCState(optax.apply_updates(state.params, upd), opt, state.step + 1), loss


def pretrain_bc(rng, model: BCPolicy, pixels, actions, *, steps: int = 1000, batch_size: int = 64,
                lr: float = 1e-4, pad: int = 4):
    """BC on demos: pixels uint8[N, T+1, H, W, C], actions [N, T, A] -> (params, losses [steps]).

    Pairs (o_t, a_t) for t < T are sampled uniformly; a pure scan, vmappable over rng.
    """
    n, t, a = actions.shape
    obs = pixels[:, :t].reshape((n * t,) + pixels.shape[2:])
    acts = actions.reshape(n * t, a)
    k_init, k_loop = jax.random.split(rng)
    state = bc_init(k_init, model, obs.shape[1:], lr)

    def body(s, key):
        k1, k2 = jax.random.split(key)
        idx = jax.random.randint(k1, (batch_size,), 0, n * t)
        s, loss = bc_update(s, model, obs[idx], acts[idx], k2, lr, pad)
        return s, loss

    state, losses = jax.lax.scan(body, state, jax.random.split(k_loop, steps))
    return state.params, losses
