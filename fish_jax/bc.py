"""Phase 1: behaviour cloning of encoder + BC head on the demos (MSE, random shift).

Optionally (`aux_weight > 0`) a linear head on z also regresses each frame's
*remaining motion*: the sum of the demo's actions from that frame to the episode's end,
i.e. where the demo's end effector is still going to move.  With delta-position actions
that is the offset from the tip to the goal, so the encoder is asked to represent it
continuously rather than only to recognise the demo and the phase; it needs nothing
beyond the demos.  See ARCHITECTURE.md, "Encoder head and BC's remaining-motion target".

Optionally (`object_weight > 0`, keypoint encoder) first frames at other placements, with
no actions, ask the keypoints to locate the placed object: their target is the object's
image location read off the frames' differences (`fish_jax.object_location`), and the
loss is the squared distance from it to the *nearest* keypoint, so one keypoint comes to
sit on the object while the others stay free for BC (docs/one-demo.md).

Optionally (`equivariance_weight > 0`, keypoint encoder) the keypoints are asked to move
with the image: a few of the batch's frames are shifted a second time, and each keypoint's
move between the two crops should equal the shift between them (the random shift alone
teaches the action head to ignore a shift, which keypoints that jump satisfy as well)."""
from __future__ import annotations

from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from fish_jax.encoder import Encoder, random_shift_with_offsets
from fish_jax.object_location import first_frame_object_pixels, keypoint_pixel, pixels_to_keypoints, shifted_pixels

EQUIVARIANCE_BATCH = 8  # frames of each BC batch shifted a second time for the equivariance term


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
    """Encoder followed by the BC head; `encode` gives features only.
    `encoder_head`: "dense" (the paper's) or "keypoints" (see fish_jax.encoder);
    `remaining_head`: add the linear remaining-motion head (module doc); `num_filters`:
    the encoder's conv width."""
    action_dim: int
    feature_dim: int = 512
    hidden: int = 1024
    encoder_head: str = "dense"
    num_filters: int = 32
    remaining_head: bool = False

    def setup(self):
        self.encoder = Encoder(feature_dim=self.feature_dim, head=self.encoder_head, num_filters=self.num_filters)
        self.head = BCHead(self.action_dim, self.hidden)
        if self.remaining_head:
            self.remaining = nn.Dense(self.action_dim)

    def __call__(self, obs):
        return self.head(self.encoder(obs))

    def encode(self, obs):
        return self.encoder(obs)

    def act_from_features(self, z):
        return self.head(z)

    def remaining_from_features(self, z):
        """Predicted remaining motion from features (needs `remaining_head`)."""
        return self.remaining(z)

    def all_heads(self, obs):
        """(action, remaining motion or None); what `bc_init` initialises through."""
        z = self.encoder(obs)
        return self.head(z), self.remaining(z) if self.remaining_head else None

    def features_and_heads(self, obs):
        """(z, action, remaining motion or None)."""
        z = self.encoder(obs)
        return z, self.head(z), self.remaining(z) if self.remaining_head else None


class BCState(NamedTuple):
    params: dict
    opt_state: optax.OptState
    step: jax.Array


def bc_init(rng, model: BCPolicy, obs_shape, lr: float = 1e-4) -> BCState:
    params = model.init(rng, jnp.zeros((1,) + tuple(obs_shape), jnp.uint8), method=BCPolicy.all_heads)
    return BCState(params, optax.adam(lr).init(params), jnp.zeros((), jnp.int32))


def bc_loss(params, model: BCPolicy, obs, actions, remaining=None, aux_weight: float = 0.0,
            object_obs=None, object_targets=None, object_weight: float = 0.0,
            shifted_obs=None, shift=None, equivariance_weight: float = 0.0):
    """Action MSE, plus `aux_weight` x the remaining-motion MSE when the model has that head,
    plus `object_weight` x `object_keypoint_loss` on `object_obs` [b', H, W, C] with their
    targets [b', 2] in keypoint coordinates, plus `equivariance_weight` x
    `equivariance_loss` of `shifted_obs` [e, H, W, C] (obs[:e] shifted by `shift` [e, 2],
    keypoint units)."""
    with_objects = object_obs is not None and object_weight > 0
    with_shifts = shifted_obs is not None and equivariance_weight > 0
    parts = [obs] + ([object_obs] if with_objects else []) + ([shifted_obs] if with_shifts else [])
    both = jnp.concatenate(parts) if len(parts) > 1 else obs
    z, act, rem = model.apply(params, both, method=BCPolicy.features_and_heads)
    b = obs.shape[0]
    b_obj = b + (object_obs.shape[0] if with_objects else 0)
    loss = jnp.mean((act[:b] - actions) ** 2)
    if rem is not None and aux_weight > 0:
        loss = loss + aux_weight * jnp.mean((rem[:b] - remaining) ** 2)
    if with_objects:
        loss = loss + object_weight * object_keypoint_loss(z[b:b_obj], object_targets)
    if with_shifts:
        loss = loss + equivariance_weight * equivariance_loss(z[:shifted_obs.shape[0]], z[b_obj:], shift)
    return loss


def equivariance_loss(z, z_shifted, shift):
    """Mean over frames and keypoints of the squared difference between each keypoint's move
    from z [e, 2K] to z_shifted [e, 2K] (all x, then all y) and the image's shift [e, 2] (x, y)."""
    k = z.shape[-1] // 2
    dx = z_shifted[:, :k] - z[:, :k] - shift[:, :1]
    dy = z_shifted[:, k:] - z[:, k:] - shift[:, 1:]
    return jnp.mean(dx ** 2 + dy ** 2)


def object_keypoint_loss(z, targets):
    """Mean over frames of the squared distance from each target (x, y) [b, 2] to the nearest
    keypoint of z [b, 2K] (all x, then all y: the spatial softmax's layout)."""
    k = z.shape[-1] // 2
    d2 = (z[:, :k] - targets[:, :1]) ** 2 + (z[:, k:] - targets[:, 1:]) ** 2
    return jnp.mean(jnp.min(d2, -1))


def crop_move(offsets_from, offsets_to, pad: int, image_hw):
    """How far the image's content moves, in keypoint units (x, y) [..., 2], from random-shift
    crops at `offsets_from` to crops at `offsets_to` (int [..., 2], row and column)."""
    origin = jnp.zeros(offsets_from.shape[:-1] + (2,))  # where the image's pixel (0, 0) lands
    px = shifted_pixels(origin, offsets_to, pad) - shifted_pixels(origin, offsets_from, pad)
    return px * jnp.array([keypoint_pixel(image_hw[1]), keypoint_pixel(image_hw[0])])


def remaining_motion(actions):
    """Sum of each frame's remaining actions, [..., T, A] -> [..., T, A] (reverse cumsum over T)."""
    return jnp.flip(jnp.cumsum(jnp.flip(actions, -2), -2), -2)


def bc_update(state: BCState, model: BCPolicy, obs, actions, rng, lr: float = 1e-4, pad: int = 4,
              remaining=None, aux_weight: float = 0.0, object_obs=None, object_pixels=None,
              object_weight: float = 0.0, frozen_encoder: bool = False, equivariance_weight: float = 0.0):
    """One Adam step on a batch with random-shift augmentation; returns (state, loss).
    `object_obs` [b', H, W, C] with their objects' pixel locations `object_pixels` [b', 2]
    (x, y): the object term (module doc), on frames shifted like the batch's.
    `equivariance_weight` > 0: the equivariance term (module doc) on EQUIVARIANCE_BATCH frames.
    `frozen_encoder`: the encoder's gradient is zero (Adam then leaves it as it is)."""
    raw = obs
    obs, batch_offs = random_shift_with_offsets(rng, obs, pad)
    targets = shifted = shift = None
    if object_obs is not None and object_weight > 0:
        object_obs, offs = random_shift_with_offsets(jax.random.fold_in(rng, 1), object_obs, pad)
        targets = pixels_to_keypoints(shifted_pixels(object_pixels, offs, pad), obs.shape[-3:-1])
    if equivariance_weight > 0:
        e = min(EQUIVARIANCE_BATCH, obs.shape[0])
        shifted, offs = random_shift_with_offsets(jax.random.fold_in(rng, 2), raw[:e], pad)
        shift = crop_move(batch_offs[:e], offs, pad, obs.shape[-3:-1])
    loss, g = jax.value_and_grad(bc_loss)(state.params, model, obs, actions, remaining, aux_weight,
                                          object_obs, targets, object_weight, shifted, shift, equivariance_weight)
    if frozen_encoder:
        g = {**g, "params": {**g["params"], "encoder": jax.tree.map(jnp.zeros_like, g["params"]["encoder"])}}
    upd, opt = optax.adam(lr).update(g, state.opt_state, state.params)
    return BCState(optax.apply_updates(state.params, upd), opt, state.step + 1), loss


def pretrain_bc(rng, model: BCPolicy, pixels, actions, *, steps: int = 1000, batch_size: int = 64,
                lr: float = 1e-4, pad: int = 4, aux_weight: float = 0.0, object_frames=None,
                object_weight: float = 0.0, object_batch: int = 8, progress=None, progress_every: int = 100,
                encoder_params=None, equivariance_weight: float = 0.0):
    """BC on demos: pixels uint8[N, T+1, H, W, C], actions [N, T, A] -> (params, losses [steps]).

    Pairs (o_t, a_t) for t < T are sampled uniformly; a pure scan, vmappable over rng.
    `aux_weight` weighs the remaining-motion target (module doc; needs `model.remaining_head`).
    `object_frames` uint8 [K, H, W, C], first frames at K placements (the demos' among them),
    with `object_weight` > 0: the object term (module doc) on `object_batch` of them per step.
    `progress(step)`, if given, is called from inside the scan (a
    `jax.debug.callback`: host side, values unchanged) after every `progress_every` steps;
    the step is unbatched, so under vmap the pinned JAX calls it once per step (a printer
    should still tolerate one call per batch element).
    `equivariance_weight` > 0 (keypoint encoder): the equivariance term (module doc).
    `encoder_params` (the encoder's subtree, e.g. `fish_jax.encoder_weights.load_encoder_params`):
    the encoder starts from them and stays frozen; BC trains the heads only.
    """
    if aux_weight > 0 and not model.remaining_head:
        raise ValueError("aux_weight > 0 needs a BCPolicy with remaining_head=True")
    with_objects = object_frames is not None and object_weight > 0
    if with_objects and model.encoder_head != "keypoints":
        raise ValueError(f"object_weight > 0 needs the keypoint encoder, got encoder_head={model.encoder_head!r}")
    if equivariance_weight > 0 and model.encoder_head != "keypoints":
        raise ValueError(f"equivariance_weight > 0 needs the keypoint encoder, got encoder_head={model.encoder_head!r}")
    object_pixels = first_frame_object_pixels(object_frames) if with_objects else None
    n, t, a = actions.shape
    obs = pixels[:, :t].reshape((n * t,) + pixels.shape[2:])
    acts = actions.reshape(n * t, a)
    rem = remaining_motion(actions).reshape(n * t, a)
    k_init, k_loop = jax.random.split(rng)
    state = bc_init(k_init, model, obs.shape[1:], lr)
    frozen = encoder_params is not None
    if frozen:
        params = {**state.params, "params": {**state.params["params"], "encoder": encoder_params}}
        state = state._replace(params=params)
    if steps == 0:  # the initial (untrained) parameters, without building the update
        return state.params, jnp.zeros((0,))

    def body(s, xs):
        key, i = xs
        k1, k2 = jax.random.split(key)
        idx = jax.random.randint(k1, (batch_size,), 0, n * t)
        o_obs = o_px = None
        if with_objects:
            o_idx = jax.random.randint(jax.random.fold_in(k1, 1), (object_batch,), 0, object_frames.shape[0])
            o_obs, o_px = object_frames[o_idx], object_pixels[o_idx]
        s, loss = bc_update(s, model, obs[idx], acts[idx], k2, lr, pad, rem[idx], aux_weight,
                            o_obs, o_px, object_weight, frozen, equivariance_weight)
        if progress is not None:
            jax.lax.cond((i + 1) % progress_every == 0, lambda: jax.debug.callback(progress, i + 1), lambda: None)
        return s, loss

    state, losses = jax.lax.scan(body, state, (jax.random.split(k_loop, steps), jnp.arange(steps)))
    return state.params, losses
