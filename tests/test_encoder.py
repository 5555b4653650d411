import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax.encoder import Encoder, random_shift

B = 4


@pytest.fixture(scope="module")
def setup():
    obs = jax.random.randint(jax.random.PRNGKey(1), (B, 84, 84, 3), 0, 256).astype(jnp.uint8)
    fast, conv = Encoder(impl="fast", chunk=2), Encoder(impl="conv")
    params = fast.init(jax.random.PRNGKey(0), obs)
    return obs, fast, conv, params


def test_same_param_structure(setup):
    obs, fast, conv, params = setup
    p_conv = conv.init(jax.random.PRNGKey(0), obs)
    assert jax.tree.structure(p_conv) == jax.tree.structure(params)
    for a, b in zip(jax.tree.leaves(p_conv), jax.tree.leaves(params)):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)  # same init too
    assert params["params"]["Dense_0"]["kernel"].shape == (32 * 35 * 35, 512)


def test_fast_matches_conv_outputs_and_grads(setup):
    obs, fast, conv, params = setup
    yf = jax.jit(fast.apply)(params, obs)
    yc = jax.jit(conv.apply)(params, obs)
    assert yf.shape == (B, 512) and yf.dtype == jnp.float32
    np.testing.assert_allclose(yf, yc, rtol=1e-4, atol=1e-4)
    loss = lambda m: (lambda p: jnp.sum(m.apply(p, obs) * jnp.linspace(-1, 1, 512)))
    gf = jax.jit(jax.grad(loss(fast)))(params)
    gc = jax.jit(jax.grad(loss(conv)))(params)
    for a, b in zip(jax.tree.leaves(gf), jax.tree.leaves(gc)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4 * float(jnp.abs(b).max()) + 1e-6)


def test_tapped_matmul_custom_gradient_equals_autodiff():
    from fish_jax.encoder import _tapped_matmul, _tapped_matmul_fwd
    kx, kw_, kg = jax.random.split(jax.random.PRNGKey(7), 3)
    x, wm = jax.random.normal(kx, (6 * 9, 5)), jax.random.normal(kw_, (5, 9 * 4))
    g = jax.random.normal(kg, (6 * 9 - 2 * 9 - 2, 4))
    loss = lambda f: (lambda x, wm: jnp.sum(f(x, wm, 3, 3, 9) * g))
    custom = jax.grad(loss(_tapped_matmul), argnums=(0, 1))(x, wm)
    auto = jax.grad(loss(_tapped_matmul_fwd), argnums=(0, 1))(x, wm)
    for a, b in zip(custom, auto):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_leading_dims_and_uneven_chunks(setup):
    obs, fast, conv, params = setup
    y = fast.apply(params, obs[:3].reshape(3, 1, 84, 84, 3))  # 3 images, chunk 2 -> padded
    assert y.shape == (3, 1, 512)
    np.testing.assert_allclose(y[:, 0], conv.apply(params, obs[:3]), rtol=1e-4, atol=1e-4)


def test_vmap_over_params(setup):
    obs, fast, conv, params = setup
    ps = jax.vmap(lambda k: fast.init(k, obs))(jax.random.split(jax.random.PRNGKey(3), 2))
    yv = jax.jit(jax.vmap(fast.apply, in_axes=(0, None)))(ps, obs)
    for i in range(2):
        p_i = jax.tree.map(lambda x: x[i], ps)
        np.testing.assert_allclose(yv[i], fast.apply(p_i, obs), rtol=1e-5, atol=1e-5)


def test_random_shift():
    imgs = jax.random.randint(jax.random.PRNGKey(0), (2, 3, 84, 84, 3), 0, 256).astype(jnp.uint8)
    key = jax.random.PRNGKey(5)
    out = jax.jit(random_shift)(key, imgs)
    assert out.shape == imgs.shape and out.dtype == jnp.uint8
    np.testing.assert_array_equal(out, jax.jit(random_shift)(key, imgs))
    assert not np.array_equal(out, imgs)
    np.testing.assert_array_equal(random_shift(key, imgs, pad=0), imgs)
    # each image equals the edge-padded original cropped at some offset within [0, 2*pad]
    flat_in, flat_out = np.asarray(imgs).reshape(-1, 84, 84, 3), np.asarray(out).reshape(-1, 84, 84, 3)
    for a, b in zip(flat_in, flat_out):
        padded = np.pad(a, ((4, 4), (4, 4), (0, 0)), mode="edge")
        assert any(np.array_equal(padded[i:i + 84, j:j + 84], b) for i in range(9) for j in range(9))
    # vmappable over keys
    outs = jax.vmap(random_shift, in_axes=(0, None))(jax.random.split(key, 2), imgs[0])
    assert outs.shape == (2,) + imgs.shape[1:]


def test_keypoints_head_fast_matches_conv_and_has_2c_features(setup):
    obs = setup[0]
    fast, conv = Encoder(impl="fast", chunk=2, head="keypoints"), Encoder(impl="conv", head="keypoints")
    params = fast.init(jax.random.PRNGKey(0), obs)
    assert set(params["params"]) == {"Conv_0", "Conv_1", "Conv_2", "Conv_3", "inverse_temperature"}
    assert jax.tree.structure(conv.init(jax.random.PRNGKey(0), obs)) == jax.tree.structure(params)
    yf, yc = jax.jit(fast.apply)(params, obs), jax.jit(conv.apply)(params, obs)
    assert yf.shape == (B, 64) and np.all(np.abs(yf) <= 1.0)
    np.testing.assert_allclose(yf, yc, rtol=1e-4, atol=1e-5)
    loss = lambda m: (lambda p: jnp.sum(m.apply(p, obs) * jnp.linspace(-1, 1, 64)))
    for a, b in zip(jax.tree.leaves(jax.jit(jax.grad(loss(fast)))(params)),
                    jax.tree.leaves(jax.jit(jax.grad(loss(conv)))(params))):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4 * float(jnp.abs(b).max()) + 1e-7)


def test_spatial_softmax_finds_a_peak():
    from fish_jax.encoder import spatial_softmax
    h = jnp.zeros((1, 35, 35, 2)).at[0, 5, 30, 0].set(1.0).at[0, 17, 0, 1].set(1.0)
    z = spatial_softmax(h, jnp.array([50.0, 50.0]))
    # channel 0's peak at (row 5, col 30), channel 1's at (row 17, col 0); grid spans [-1, 1]
    np.testing.assert_allclose(z[0], [30 / 17 - 1, -1.0, 5 / 17 - 1, 0.0], atol=1e-4)
    flat = spatial_softmax(h, jnp.array([0.0, 0.0]))  # zero inverse temperature: uniform, centre
    np.testing.assert_allclose(flat, 0.0, atol=1e-6)


def test_unknown_head_is_refused(setup):
    with pytest.raises(ValueError, match="valid: dense, keypoints"):
        Encoder(head="pooled").init(jax.random.PRNGKey(0), setup[0])
