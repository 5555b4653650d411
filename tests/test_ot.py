import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax.ot import auto_reward_scale, cosine_cost, ot_rewards

ot = pytest.importorskip("ot")


def _pot_rewards(x, ys, eps=0.01, iters=100):
    out = []
    for y in ys:
        xn = x / np.linalg.norm(x, axis=1, keepdims=True)
        yn = y / np.linalg.norm(y, axis=1, keepdims=True)
        m = 1.0 - xn @ yn.T
        p = ot.sinkhorn(np.full(len(x), 1 / len(x)), np.full(len(y), 1 / len(y)), m, reg=eps,
                        numItermax=iters, stopThr=0.0)
        out.append(-(p * m).sum(1))
    out = np.array(out)
    return out, int(out.sum(1).argmax())


@pytest.mark.parametrize("t,tp", [(15, 15), (25, 25), (48, 48), (15, 48), (25, 15)])
@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("solver", ["scaling", "ott"])
def test_matches_pot(t, tp, n, solver):
    rng = np.random.default_rng(t * 100 + tp + n)
    x = rng.normal(size=(t, 512)).astype(np.float64)
    base = rng.normal(size=(t, 512))
    ys = [np.asarray([base[int(i * t / tp)] for i in range(tp)]) + rng.normal(scale=1.0 + k, size=(tp, 512))
          for k in range(n)]
    ref, best_ref = _pot_rewards(x, ys)
    r, best = jax.jit(lambda a, b: ot_rewards(a, b, solver=solver))(jnp.asarray(x, jnp.float32),
                                                                     jnp.asarray(np.stack(ys), jnp.float32))
    assert int(best) == best_ref
    np.testing.assert_allclose(np.asarray(r), ref[best_ref], atol=1e-4)


def test_vmap_grad_and_scale():
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(4, 25, 32)), jnp.float32)
    y = jnp.asarray(rng.normal(size=(3, 25, 32)), jnp.float32)
    rb, bb = jax.jit(jax.vmap(lambda a: ot_rewards(a, y)))(x)
    for i in range(4):
        r, b = ot_rewards(x[i], y)
        np.testing.assert_allclose(np.asarray(rb[i]), np.asarray(r), rtol=1e-5, atol=1e-6)
        assert int(bb[i]) == int(b)
    g = jax.grad(lambda a: ot_rewards(a, y)[0].sum())(x[0])
    assert g.shape == x[0].shape and bool(jnp.isfinite(g).all()) and float(jnp.abs(g).max()) > 0
    # Matching the demo itself gives a higher return than an unrelated rollout.
    assert float(ot_rewards(y[1], y)[0].sum()) > float(ot_rewards(x[0], y)[0].sum())
    assert int(ot_rewards(y[1], y)[1]) == 1
    np.testing.assert_allclose(float(auto_reward_scale(jnp.array([-2.0, -3.0]))), 4.0)
    np.testing.assert_allclose(np.asarray(cosine_cost(y[0], y[0]).diagonal()), 0.0, atol=1e-5)


def test_degenerate_rollout_stays_finite():
    """A rollout stuck on one demo frame (all mass wants one column): no overflow, same as ott."""
    rng = np.random.default_rng(1)
    y = jnp.asarray(rng.normal(size=(2, 25, 64)), jnp.float32)
    stuck = y[0, :1] + 0.01 * jnp.asarray(rng.normal(size=(25, 64)), jnp.float32)
    r, _ = ot_rewards(stuck, y)
    r_ott, _ = ot_rewards(stuck, y, solver="ott")
    assert bool(jnp.isfinite(r).all())
    np.testing.assert_allclose(np.asarray(r), np.asarray(r_ott), atol=1e-4)
    with pytest.raises(ValueError, match="valid: scaling, ott"):
        ot_rewards(stuck, y, solver="pot")
