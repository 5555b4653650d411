import jax
import jax.numpy as jnp
import numpy as np

from fish_jax.base import demo_keys_values, knn_lwr, nearest_demo, openloop_action


def test_knn_lwr_matches_brute_force():
    rng = np.random.default_rng(0)
    keys, values = rng.normal(size=(60, 16)), rng.normal(size=(60, 3))
    f = jax.jit(knn_lwr, static_argnums=3)
    for k in (1, 5, 60):
        for _ in range(5):
            q = rng.normal(size=16)
            d = np.sqrt(((keys - q) ** 2).sum(1))
            idx = np.argsort(d)[:k]
            w = np.exp(-d[idx] - (-d[idx]).max())
            w /= w.sum()
            ref = w @ values[idx]
            out = f(jnp.asarray(q, jnp.float32), jnp.asarray(keys, jnp.float32), jnp.asarray(values, jnp.float32), k)
            np.testing.assert_allclose(np.asarray(out), ref, rtol=1e-4, atol=1e-5)
    qs = jnp.asarray(rng.normal(size=(7, 16)), jnp.float32)
    batched = jax.vmap(lambda q: knn_lwr(q, jnp.asarray(keys, jnp.float32), jnp.asarray(values, jnp.float32), 5))(qs)
    assert batched.shape == (7, 3)


def test_openloop_and_nearest_demo():
    acts = jnp.arange(20 * 3, dtype=jnp.float32).reshape(20, 3)
    for t in (0, 7, 19, 25):
        np.testing.assert_array_equal(np.asarray(openloop_action(acts, jnp.asarray(t))), np.asarray(acts[min(t, 19)]))
    feats = jnp.stack([jnp.full((5, 4), float(i)) for i in range(3)])
    assert int(nearest_demo(jnp.full(4, 1.9), feats)) == 2
    keys, values = demo_keys_values(feats, jnp.zeros((3, 4, 2)))
    assert keys.shape == (12, 4) and values.shape == (12, 2)
