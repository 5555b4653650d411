"""User-supplied encoder weights: the `Encoder`'s parameters as a flat .npz file.

The paper's Table IV runs FISH on encoders pretrained on internet data (ImageNet, R3M,
MVP).  Nothing here downloads weights; a user who has some converts them to this
project's encoder (`fish_jax.encoder.Encoder`: four 3x3 convs, then the dense or the
keypoint head) and saves them with `save_encoder_params`.  `TrainConfig.encoder_weights`
(`--set encoder_weights=PATH`) then puts them in place of BC's encoder and keeps them
frozen in phase 1: BC trains its heads on their features.

File format: one array per parameter, keyed by its path in the encoder's parameter tree
joined with "/" (e.g. "Conv_0/kernel", "Dense_0/bias"), float32.
"""
from __future__ import annotations

import hashlib

import jax
import numpy as np

__all__ = ["save_encoder_params", "load_encoder_params", "weights_digest"]


def _flat(tree) -> dict:
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        flat["/".join(str(getattr(k, "key", k)) for k in path)] = leaf
    return flat


def save_encoder_params(path: str, params) -> None:
    """Save an `Encoder`'s parameter tree (the `params` collection's content, e.g.
    `BCPolicy` params["params"]["encoder"]) as a flat .npz."""
    np.savez(path, **{k: np.asarray(v, np.float32) for k, v in _flat(params).items()})


def load_encoder_params(path: str, like):
    """The encoder parameters saved at `path`, in the structure of `like` (a parameter tree
    or its `jax.eval_shape`).  Raises ValueError naming what is missing, extra or of the
    wrong shape."""
    try:
        with np.load(path, allow_pickle=False) as f:
            saved = {k: f[k] for k in f.files}
    except (OSError, ValueError) as e:
        raise ValueError(f"encoder weights {path!r}: not a readable .npz ({type(e).__name__})") from None
    want = _flat(like)
    missing, extra = sorted(set(want) - set(saved)), sorted(set(saved) - set(want))
    if missing or extra:
        raise ValueError(f"encoder weights {path!r} do not fit this encoder: missing {missing or 'none'}, "
                         f"unexpected {extra or 'none'}")
    wrong = [f"{k} {saved[k].shape} (expected {tuple(want[k].shape)})" for k in want
             if saved[k].shape != tuple(want[k].shape)]
    if wrong:
        raise ValueError(f"encoder weights {path!r}: wrong shapes: {', '.join(wrong)}")
    leaves = [np.asarray(saved[k], np.float32) for k in want]
    return jax.tree.unflatten(jax.tree.structure(like), leaves)


def weights_digest(path: str) -> str:
    """A short digest of the file's bytes (phase 1's cache key)."""
    with open(path, "rb") as f:
        return hashlib.sha1(f.read()).hexdigest()[:10]
