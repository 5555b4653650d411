"""FISH / DrQ-v2 image encoder (flax.linen) with a CPU-fast convolution path.

Architecture (both implementations, identical parameter pytree):
    obs uint8 [..., 84, 84, C] -> obs/255 - 0.5
    Conv(C->32, 3x3, stride 2, VALID) -> ReLU -> 3 x [Conv(32->32, 3x3, VALID) -> ReLU]
    -> flatten (h, w, c order; 32*35*35 = 39200) -> Dense(512) -> LayerNorm -> tanh

Why ``impl="fast"`` is fast on CPU (measured on 2 cores, batch 64):
  * XLA:CPU convolutions (and any formulation that materialises 10-100 MB
    intermediates such as im2col) are bound by memory bandwidth (~5-10 GB/s on
    this machine), not FLOPs.  The fast path therefore runs the conv stack over
    the batch in small chunks (``lax.map``) so each chunk's activations stay
    in L2 cache.  Chunked ``lax.conv`` has a catastrophically slow backward
    pass (its weight-gradient conv is a bad case), so it is not used here.
  * Every conv is written as ONE well-shaped matmul plus one fused
    shifted-sum: activations are kept as a flat ``[rows, C]`` matrix of image
    rows W pixels wide (the last kw-1 columns of a layer's output are invalid
    and cropped before the next layer), so tap (di, dj) is a contiguous row
    offset ``di*W + dj``.  ``Y = X @ W[C, 9*O]`` and then
    ``out[p] = sum_k Y[p + off_k, k*O:(k+1)*O]`` (XLA fuses the 9 slices+adds
    into a single loop).  Its backward (a custom VJP) is again two large-K
    matmuls: autodiff would split the weight gradient into nine thin dots.
  * The stride-2 first layer becomes a stride-1 2x2 conv after
    space-to-depth (84x84xC -> 42x42x4C).  Each layer's output is cropped to its
    valid pixels and re-flattened at its own width (41, 39, 37) for the next.
All math is float32; outputs match ``impl="conv"`` to ~1e-5.

``head="keypoints"`` replaces flatten -> Dense -> LayerNorm -> tanh by a spatial softmax
(Levine et al. 2016): each of the last conv's channels, scaled by a learned inverse
temperature, is a distribution over its grid (35x35 for 84x84 input) whose expected
(x, y) in [-1, 1] is one keypoint, so z = (x_1..x_C, y_1..y_C) has 2C dimensions.
Keypoints move continuously with the objects they track; ARCHITECTURE.md ("Encoder
head") says what that changed on peg-in-cup.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import flax.linen as nn
from jax import lax

__all__ = ["Encoder", "HEADS", "encoder_feature_dim", "pixel_to_keypoint", "random_shift", "random_shift_with_offsets",
           "spatial_softmax"]

HEADS = ("dense", "keypoints")


def encoder_feature_dim(head: str, feature_dim: int = 512, num_filters: int = 32) -> int:
    """Width of z: `feature_dim` for the paper's dense head, 2 x filters for keypoints."""
    if head not in HEADS:
        raise ValueError(f"unknown encoder head {head!r}; valid: {', '.join(HEADS)}")
    return feature_dim if head == "dense" else 2 * num_filters


class _ConvParams(nn.Module):
    """Holds a conv's kernel/bias with exactly nn.Conv's names, shapes and init."""
    features: int
    in_features: int
    kernel_size: tuple = (3, 3)

    @nn.compact
    def __call__(self):
        k = self.param("kernel", nn.initializers.lecun_normal(),
                       (*self.kernel_size, self.in_features, self.features), jnp.float32)
        b = self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32)
        return k, b


def _space_to_depth(x):
    """[b, H, W, C] -> [b, H/2, W/2, 4C], channel order (pi, pj, c)."""
    b, h, w, c = x.shape
    x = x.reshape(b, h // 2, 2, w // 2, 2, c).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(b, h // 2, w // 2, 4 * c)


def _stride2_kernel_to_s2d(w):
    """3x3 stride-2 kernel [3,3,C,O] -> equivalent 2x2 stride-1 kernel [2,2,4C,O] on s2d input."""
    c, o = w.shape[2:]
    w = jnp.pad(w, ((0, 1), (0, 1), (0, 0), (0, 0)))          # 4x4, index 2a+p
    w = w.reshape(2, 2, 2, 2, c, o).transpose(0, 2, 1, 3, 4, 5)  # (ai, aj, pi, pj, c, o)
    return w.reshape(2, 2, 4 * c, o)


def _tap_offsets(kh, kw, row_width):
    """Row offset of each tap (di, dj) in the flat layout, in the kernel's (di, dj) order."""
    return [di * row_width + dj for di in range(kh) for dj in range(kw)]


def _tapped_matmul_fwd(x, wm, kh, kw, row_width):
    """out[p] = sum_k (x @ wm)[p + off_k, k-th block of O columns]: all taps in one matmul."""
    o = wm.shape[1] // (kh * kw)
    length = x.shape[0] - (kh - 1) * row_width - (kw - 1)
    y = x @ wm
    out = None
    for k, s in enumerate(_tap_offsets(kh, kw, row_width)):
        t = y[s:s + length, k * o:(k + 1) * o]
        out = t if out is None else out + t
    return out


def _tapped_matmul_vjp_fwd(x, wm, kh, kw, row_width):
    return _tapped_matmul_fwd(x, wm, kh, kw, row_width), (x, wm)


def _tapped_matmul_vjp_bwd(kh, kw, row_width, res, g):
    # Autodiff would split the weight gradient into one thin [C, rows] x [rows, O] dot per
    # tap (slow on XLA:CPU); materialising the taps' output gradient as one [rows, kh*kw*O]
    # matrix (the barrier keeps XLA from splitting it again) makes both gradients single
    # large-K matmuls.  Same arithmetic: the gradients are bitwise those of autodiff here.
    x, wm = res
    n, length = x.shape[0], g.shape[0]
    dy = jnp.concatenate([jnp.pad(g, ((s, n - length - s), (0, 0)))
                          for s in _tap_offsets(kh, kw, row_width)], 1)
    dy = lax.optimization_barrier(dy)
    return dy @ wm.T, x.T @ dy


_tapped_matmul = jax.custom_vjp(_tapped_matmul_fwd, nondiff_argnums=(2, 3, 4))
_tapped_matmul.defvjp(_tapped_matmul_vjp_fwd, _tapped_matmul_vjp_bwd)


def _flat_conv(x, w, b, row_width):
    """VALID stride-1 conv on a flat [rows, C] activation with fixed row width.

    One matmul to all taps' outputs, then a fused sum of row-shifted slices.
    Output has ``rows - (kh-1)*row_width - (kw-1)`` rows (same flat layout).
    """
    kh, kw, c, o = w.shape
    wm = jnp.transpose(w, (2, 0, 1, 3)).reshape(c, kh * kw * o)
    return jax.nn.relu(_tapped_matmul(x, wm, kh, kw, row_width) + b)


def _fast_conv_stack(x, convs):
    """x float [b, 84, 84, C] -> [b, 35, 35, 32] via the flat formulation.

    Each layer's output is cropped to its valid pixels and re-flattened at its own width
    (41, 39, 37), so the next layer's matmul skips the invalid columns and rows: 0.91x
    the time of one 42-wide layout for the stack's forward + backward, forward bitwise equal.
    """
    bsz = x.shape[0]
    xs = _space_to_depth(x)
    hh, ww = xs.shape[1], xs.shape[2]
    h = xs.reshape(bsz * hh * ww, xs.shape[-1])
    for i, (w, bb) in enumerate(convs):
        w = _stride2_kernel_to_s2d(w) if i == 0 else w
        h = _flat_conv(h, w, bb, ww)
        oh, ow = hh - w.shape[0] + 1, ww - w.shape[1] + 1
        h = jnp.pad(h, ((0, bsz * hh * ww - h.shape[0]), (0, 0))).reshape(bsz, hh, ww, -1)[:, :oh, :ow]
        hh, ww = oh, ow
        if i < len(convs) - 1:
            h = h.reshape(bsz * hh * ww, -1)
    return h


@jax.custom_jvp
def _softmax_over_positions(x):
    """`jax.nn.softmax(x, axis=1)` with its normalisation written as a product with the
    reciprocal, which is what XLA:CPU's simplifier makes of the quotient on one device.
    Written out, the same arithmetic compiles on a multi-device mesh, where the simplifier
    left one quotient in the gradient (0.5 ulp apart; BC's Adam grew it to 3e-4 in 40 steps)."""
    e = jnp.exp(x - jnp.max(x, 1, keepdims=True))
    return e * (1.0 / jnp.sum(e, 1, keepdims=True))


@_softmax_over_positions.defjvp
def _softmax_over_positions_jvp(primals, tangents):  # jax.nn.softmax's own JVP
    (x,), (x_dot,) = primals, tangents
    y = _softmax_over_positions(x)
    return y, y * (x_dot - (y * x_dot).sum(1, keepdims=True))


def spatial_softmax(h, inverse_temperature):
    """h [b, H, W, C] -> expected (x, y) in [-1, 1] per channel, [b, 2C] (all x, then all y)."""
    b, hh, ww, c = h.shape
    att = _softmax_over_positions(h.reshape(b, hh * ww, c) * inverse_temperature).reshape(b, hh, ww, c)
    xs, ys = jnp.linspace(-1.0, 1.0, ww), jnp.linspace(-1.0, 1.0, hh)
    return jnp.concatenate([jnp.einsum("bhwc,w->bc", att, xs), jnp.einsum("bhwc,h->bc", att, ys)], -1)


class Encoder(nn.Module):
    """DrQ-v2/FISH pixel encoder: uint8 [..., H, W, C] -> float32 [..., feature_dim].

    impl="fast": chunked flat-matmul convolutions (fast on CPU, see module doc);
    impl="conv": plain flax nn.Conv reference. Both share one parameter pytree
    (Conv_0..Conv_3, then Dense_0 + LayerNorm_0 or the keypoints' inverse_temperature),
    so params are interchangeable between impls.
    head="dense": the paper's (z has feature_dim); "keypoints": spatial softmax (z has
    2 x num_filters; feature_dim is unused).
    ``chunk`` = images per lax.map step of the fast conv stack.
    """
    feature_dim: int = 512
    impl: str = "fast"
    num_filters: int = 32
    chunk: int = 2
    head: str = "dense"

    @nn.compact
    def __call__(self, obs):
        lead = obs.shape[:-3]
        hgt, wid, cin = obs.shape[-3:]
        x = obs.reshape((-1, hgt, wid, cin)).astype(jnp.float32) / 255.0 - 0.5
        bsz = x.shape[0]
        nf = self.num_filters
        if self.impl == "conv":
            h = x
            for i in range(4):
                h = nn.Conv(nf, (3, 3), strides=(2, 2) if i == 0 else (1, 1),
                            padding="VALID", name=f"Conv_{i}")(h)
                h = nn.relu(h)
        elif self.impl == "fast":
            if hgt % 2 or wid % 2:
                raise ValueError("impl='fast' needs even H and W")
            convs = [_ConvParams(nf, cin if i == 0 else nf, name=f"Conv_{i}")() for i in range(4)]
            ch = max(1, min(self.chunk, bsz))
            nchunks = math.ceil(bsz / ch)
            pad = nchunks * ch - bsz
            xp = jnp.pad(x, ((0, pad), (0, 0), (0, 0), (0, 0))) if pad else x
            xp = xp.reshape(nchunks, ch, hgt, wid, cin)
            h = lax.map(lambda xc: _fast_conv_stack(xc, convs), xp)
            h = h.reshape((nchunks * ch,) + h.shape[2:])[:bsz]
        else:
            raise ValueError(f"unknown impl {self.impl!r}")
        dim = encoder_feature_dim(self.head, self.feature_dim, nf)
        if self.head == "keypoints":
            # Initial temperature 0.1: ReLU maps of O(1) give peaked but not one-hot attention.
            inv_t = self.param("inverse_temperature", nn.initializers.constant(10.0), (nf,), jnp.float32)
            h = spatial_softmax(h, inv_t)
        else:
            h = nn.Dense(self.feature_dim, name="Dense_0")(h.reshape(bsz, -1))
            h = jnp.tanh(nn.LayerNorm(name="LayerNorm_0")(h))
        return h.reshape(lead + (dim,))


def random_shift(rng, images, pad: int = 4):
    """DrQ random shift: replicate-pad by ``pad`` then random-crop back to HxW.

    images: [..., H, W, C] (any dtype, e.g. uint8); each image gets its own
    integer shift in [-pad, pad] per axis. Jittable and vmappable; pad=0 is identity.
    """
    return random_shift_with_offsets(rng, images, pad)[0]


def random_shift_with_offsets(rng, images, pad: int = 4):
    """`random_shift`, also returning each image's crop offset int[..., 2] (row, column)
    in the padded image (``pad`` in both is no shift)."""
    lead = images.shape[:-3]
    if pad == 0:
        return images, jnp.zeros(lead + (2,), jnp.int32)
    h, w, c = images.shape[-3:]
    flat = images.reshape((-1, h, w, c))
    n = flat.shape[0]
    padded = jnp.pad(flat, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offs = jax.random.randint(rng, (n, 2), 0, 2 * pad + 1)

    def crop(img, off):
        return lax.dynamic_slice(img, (off[0], off[1], 0), (h, w, c))

    out = jax.vmap(crop)(padded, offs)
    return out.reshape(lead + (h, w, c)), offs.reshape(lead + (2,))


def pixel_to_keypoint(pixels, image_size: int):
    """Image pixel coordinates [...] -> the spatial softmax's [-1, 1] coordinates (one axis).

    A cell j of the last conv map is centred on image pixel 2j + 7 (a 3x3 stride-2 conv, then
    three 3x3 stride-1 ones, all VALID), and the spatial softmax maps j = 0..n-1 to -1..1."""
    n = (image_size - 3) // 2 + 1 - 6
    return -1.0 + 2.0 * (pixels - 7.0) / 2.0 / (n - 1)
