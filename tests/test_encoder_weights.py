"""User-supplied encoder weights (fish_jax.encoder_weights): saved, loaded, checked, and frozen
in phase 1. The weights are made here: no pretrained ones exist on this machine."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax.bc import BCPolicy, pretrain_bc
from fish_jax.encoder import Encoder
from fish_jax.encoder_weights import load_encoder_params, save_encoder_params


def _encoder_like(head):
    model = BCPolicy(action_dim=3, encoder_head=head, remaining_head=True)
    return jax.eval_shape(lambda: model.init(jax.random.PRNGKey(0), jnp.zeros((1, 84, 84, 3), jnp.uint8),
                                             method=BCPolicy.all_heads))["params"]["encoder"]


def test_weights_round_trip_and_bad_files_name_what_is_wrong(tmp_path):
    mine = Encoder(head="keypoints").init(jax.random.PRNGKey(5), jnp.zeros((1, 84, 84, 3), jnp.uint8))["params"]
    path = str(tmp_path / "mine.npz")
    save_encoder_params(path, mine)
    loaded = load_encoder_params(path, _encoder_like("keypoints"))
    for a, b in zip(jax.tree.leaves(mine), jax.tree.leaves(loaded)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match=r"missing \['Dense_0/bias', 'Dense_0/kernel'.*unexpected \['inverse_temperature"):
        load_encoder_params(path, _encoder_like("dense"))  # keypoint weights for the dense head
    flat = dict(np.load(path))
    flat["Conv_0/kernel"] = flat["Conv_0/kernel"][..., :16]
    np.savez(tmp_path / "narrow.npz", **flat)
    with pytest.raises(ValueError, match=r"wrong shapes: Conv_0/kernel \(3, 3, 3, 16\) \(expected \(3, 3, 3, 32\)\)"):
        load_encoder_params(str(tmp_path / "narrow.npz"), _encoder_like("keypoints"))
    (tmp_path / "junk.npz").write_text("no")
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_encoder_params(str(tmp_path / "junk.npz"), _encoder_like("keypoints"))


def test_phase1_keeps_supplied_weights_frozen_and_trains_the_heads(peg_demos):
    model = BCPolicy(action_dim=3, encoder_head="keypoints")
    mine = Encoder(head="keypoints").init(jax.random.PRNGKey(5), jnp.zeros((1, 84, 84, 3), jnp.uint8))["params"]
    pixels, actions = jnp.asarray(peg_demos.pixels), jnp.asarray(peg_demos.actions, jnp.float32)
    train = jax.jit(lambda k, enc: pretrain_bc(k, model, pixels, actions, steps=3, batch_size=4, encoder_params=enc))
    params, losses = train(jax.random.PRNGKey(0), mine)
    assert np.isfinite(np.asarray(losses)).all()
    for a, b in zip(jax.tree.leaves(mine), jax.tree.leaves(params["params"]["encoder"])):
        np.testing.assert_array_equal(a, b)
    init = model.init(jax.random.split(jax.random.PRNGKey(0))[0], pixels[0, :1], method=BCPolicy.all_heads)
    moved = [float(jnp.abs(a - b).max()) for a, b in zip(jax.tree.leaves(init["params"]["head"]),
                                                        jax.tree.leaves(params["params"]["head"]))]
    assert max(moved) > 0  # the head trained
