"""Where the placed object is in an episode's first frame, read from pixels alone.

At an episode's first frame the robot is at its home pose and only the placement
varies.  Two regimes, told apart from the frames themselves:

- The object moves further than its size (peg-in-cup: a cup 5.8 cm wide over 16 cm).
  The per-pixel median over the frames is the scene without the object (each pixel is
  covered by it in few of them), and what a frame differs from the median by is its
  placed object: the centroid of that difference is its image location.  32 first
  frames locate the cup to 0.3 cm (RMS of an affine fit to its placement; docs/one-demo.md).
- The object moves by a fraction of its size (key insertion: a lock 2.8 cm wide moved
  by millimetres).  The median is the object at about the median placement, a frame's
  difference from it is the object's edges at both places, and that centroid moves only
  about half as far as the object.  Instead each frame is registered to the median: the
  shift of the median, searched over whole pixels and refined by a V-shaped fit, that best
  explains the frame where the frames vary.  It locates the lock to 0.3 px RMS where the
  centroid is off by 1.4 px and moves at 0.6 of the lock's rate along the image's y.

The registration is used when its best shift explains at least a quarter of the frames'
difference from the median (median over frames): on peg-in-cup it explains 0.3%,
on key insertion 55%.

BC uses it as a target for the keypoint encoder (`fish_jax.bc`: one keypoint is asked to
sit on it), so that a keypoint tracks the placed object although the demos, one of them
perhaps, show it at one or three places.  It assumes what `fish_jax.relational`'s roles
assume: a robot that starts each episode at the same pose under a fixed camera.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from fish_jax.encoder import pixel_to_keypoint

__all__ = ["first_frame_object_pixels", "first_frame_object_keypoints", "keypoint_pixel", "pixels_to_keypoints",
           "shifted_pixels"]


def first_frame_object_pixels(frames, threshold: float = 0.1, max_shift: int = 16,
                              registered_fraction: float = 0.25):
    """frames uint8 [K, H, W, C], first frames at K placements -> [K, 2] (x, y) image locations.

    The difference centroids, or where the median registration explains at least
    `registered_fraction` of the difference, the registered shifts (searched up to
    `max_shift` pixels each way) added to the centroids' mean (module doc).
    """
    if frames.ndim != 4 or frames.shape[0] < 3:
        raise ValueError(f"need first frames [K >= 3, H, W, C], got shape {tuple(frames.shape)}")
    f = frames.astype(jnp.float32)
    median = jnp.median(f, axis=0)
    centroids, varying = _difference_centroids(f, median, threshold)
    shifts, explained = _registered_shifts(f, median, varying, max_shift)
    registered = centroids.mean(0) + shifts - shifts.mean(0)
    return jnp.where(jnp.median(explained) >= registered_fraction, registered, centroids)


def _difference_centroids(f, median, threshold):
    """Each frame's centroid of |frame - median| summed over channels, pixels under
    `threshold` x that frame's largest difference dropped (soft edges and small lighting
    changes); a frame equal to the median gives the image's centre.  Also the pixels that
    pass in any frame [H, W]."""
    diff = jnp.abs(f - median).sum(-1)  # [K, H, W]
    peak = diff.reshape(diff.shape[0], -1).max(1)[:, None, None]
    w = jnp.where(diff >= threshold * peak, diff, 0.0)
    h, wd = diff.shape[1:]
    ys, xs = jnp.arange(h, dtype=jnp.float32), jnp.arange(wd, dtype=jnp.float32)
    total = w.sum((1, 2))
    safe = jnp.maximum(total, 1e-6)
    cx = jnp.where(total > 0, jnp.einsum("khw,w->k", w, xs) / safe, (wd - 1) / 2)
    cy = jnp.where(total > 0, jnp.einsum("khw,h->k", w, ys) / safe, (h - 1) / 2)
    return jnp.stack([cx, cy], -1), (w > 0).any(0)


def _registered_shifts(f, median, varying, max_shift):
    """Per frame, the (x, y) shift of the median that best matches it on the `varying`
    pixels (squared error over whole-pixel shifts, refined by a V through the best one and
    its neighbours), and the fraction of the unshifted error that it removes."""
    k, h, w, _ = f.shape
    r = max_shift
    padded = jnp.pad(median, ((r, r), (r, r), (0, 0)), mode="edge")
    offsets = jnp.arange(-r, r + 1)
    grid = jnp.stack(jnp.meshgrid(offsets, offsets, indexing="ij"), -1).reshape(-1, 2)  # (dy, dx)

    def cost(shift):
        moved = jax.lax.dynamic_slice(padded, (r - shift[0], r - shift[1], 0), (h, w, f.shape[-1]))
        return jnp.where(varying, ((f - moved) ** 2).sum(-1), 0.0).sum((1, 2))  # [K]

    n = 2 * r + 1
    costs = jax.lax.map(cost, grid).T.reshape(k, n, n)  # [K, dy, dx]
    best = jnp.argmin(costs.reshape(k, -1), axis=1)
    i, j = best // n, best % n

    def refine(c_minus, c0, c_plus):
        # the equiangular (V) fit: hard-edged frames give an error linear in the shift
        rise = jnp.maximum(c_minus, c_plus) - c0
        return jnp.where(rise > 0, 0.5 * (c_minus - c_plus) / jnp.maximum(rise, 1e-12), 0.0)

    rows = jnp.arange(k)
    at = lambda di, dj: costs[rows, jnp.clip(i + di, 0, n - 1), jnp.clip(j + dj, 0, n - 1)]
    inner_i, inner_j = (i > 0) & (i < n - 1), (j > 0) & (j < n - 1)
    sy = jnp.where(inner_i, refine(at(-1, 0), at(0, 0), at(1, 0)), 0.0)
    sx = jnp.where(inner_j, refine(at(0, -1), at(0, 0), at(0, 1)), 0.0)
    shifts = jnp.stack([j - r + sx, i - r + sy], -1).astype(jnp.float32)
    unshifted = costs[:, r, r]
    explained = 1.0 - at(0, 0) / jnp.maximum(unshifted, 1e-6)
    return shifts, explained


def first_frame_object_keypoints(frames):
    """`first_frame_object_pixels` in the keypoint encoder's [-1, 1] coordinates, [K, 2] (x, y)."""
    return pixels_to_keypoints(first_frame_object_pixels(frames), frames.shape[-3:-1])


def pixels_to_keypoints(pixels, image_hw):
    """Pixel locations [..., 2] (x, y) in images of (height, width) -> keypoint coordinates."""
    return jnp.stack([pixel_to_keypoint(pixels[..., 0], image_hw[1]), pixel_to_keypoint(pixels[..., 1], image_hw[0])], -1)


def keypoint_pixel(image_size: int) -> float:
    """One input pixel in keypoint units."""
    return float(pixel_to_keypoint(1.0, image_size) - pixel_to_keypoint(0.0, image_size))


def shifted_pixels(pixels, offsets, pad: int):
    """Pixel locations [..., 2] (x, y) after `fish_jax.encoder.random_shift`'s crop at
    `offsets` [..., 2] (row, column) of the image padded by `pad`."""
    return pixels + pad - offsets[..., ::-1].astype(pixels.dtype)
