"""Where the placed object is in an episode's first frame, read from pixels alone.

At an episode's first frame the robot is at its home pose and only the placement
varies, so across first frames at several placements the per-pixel median is the scene
without the object (each pixel is covered by the object in few of them), and what a
frame differs from that median by is its placed object.  The centroid of that
difference is the object's image location: on peg-in-cup, 32 first frames locate the cup
to 0.3 cm (RMS of an affine fit to its placement; docs/one-demo.md).

BC uses it as a target for the keypoint encoder (`fish_jax.bc`: one keypoint is asked to
sit on it), so that a keypoint tracks the placed object although the demos, one of them
perhaps, show it at one or three places.  It assumes what `fish_jax.relational`'s roles
assume: a robot that starts each episode at the same pose under a fixed camera.
"""
from __future__ import annotations

import jax.numpy as jnp

from fish_jax.encoder import pixel_to_keypoint

__all__ = ["first_frame_object_pixels", "first_frame_object_keypoints", "keypoint_pixel", "pixels_to_keypoints",
           "shifted_pixels"]


def first_frame_object_pixels(frames, threshold: float = 0.1):
    """frames uint8 [K, H, W, C], first frames at K placements -> [K, 2] (x, y) pixel centroids.

    Each frame's absolute difference from the per-pixel median over the K frames, summed over
    channels; pixels below `threshold` x that frame's largest difference are dropped (soft
    edges and small lighting changes).  A frame equal to the median (no visible object)
    gives the image's centre.
    """
    if frames.ndim != 4 or frames.shape[0] < 3:
        raise ValueError(f"need first frames [K >= 3, H, W, C], got shape {tuple(frames.shape)}")
    f = frames.astype(jnp.float32)
    diff = jnp.abs(f - jnp.median(f, axis=0)).sum(-1)  # [K, H, W]
    peak = diff.reshape(diff.shape[0], -1).max(1)[:, None, None]
    w = jnp.where(diff >= threshold * peak, diff, 0.0)
    h, wd = diff.shape[1:]
    ys, xs = jnp.arange(h, dtype=jnp.float32), jnp.arange(wd, dtype=jnp.float32)
    total = w.sum((1, 2))
    safe = jnp.maximum(total, 1e-6)
    cx = jnp.where(total > 0, jnp.einsum("khw,w->k", w, xs) / safe, (wd - 1) / 2)
    cy = jnp.where(total > 0, jnp.einsum("khw,h->k", w, ys) / safe, (h - 1) / 2)
    return jnp.stack([cx, cy], -1)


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
