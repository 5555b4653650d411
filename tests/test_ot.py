import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax.ot import auto_reward_scale, cosine_cost, euclidean_cost, ot_rewards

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


@pytest.mark.parametrize("t,tp", [(25, 25), (15, 48)])
def test_euclidean_cost_matches_pot(t, tp):
    """ROT's sinkhorn_euclidean: the plain Euclidean distance (POT's metric="euclidean")."""
    rng = np.random.default_rng(t + tp)
    x = rng.normal(scale=0.3, size=(t, 64))
    ys = [x[np.linspace(0, t - 1, tp).astype(int)] + rng.normal(scale=0.1 * (k + 1), size=(tp, 64)) for k in range(3)]
    refs = []
    for y in ys:
        m = ot.dist(x, y, metric="euclidean")
        p = ot.sinkhorn(np.full(t, 1 / t), np.full(tp, 1 / tp), m, reg=0.01, numItermax=100, stopThr=0.0)
        refs.append(-(p * m).sum(1))
    best_ref = int(np.array(refs).sum(1).argmax())
    xj, yj = jnp.asarray(x, jnp.float32), jnp.asarray(np.stack(ys), jnp.float32)
    np.testing.assert_allclose(np.asarray(euclidean_cost(xj, yj)[1]), ot.dist(x, ys[1], metric="euclidean"),
                               rtol=1e-4, atol=1e-4)
    r, best = jax.jit(lambda a, b: ot_rewards(a, b, cost="euclidean"))(xj, yj)
    assert int(best) == best_ref
    np.testing.assert_allclose(np.asarray(r), refs[best_ref], atol=1e-4)
    # The cosine cost cannot see a pure rescaling of the demo; the Euclidean cost can.
    r_cos_far, _ = ot_rewards(2 * yj[0], yj[0])
    r_cos_same, _ = ot_rewards(yj[0], yj[0])
    np.testing.assert_allclose(float(r_cos_far.sum()), float(r_cos_same.sum()), atol=1e-4)
    r_euc_far, _ = ot_rewards(2 * yj[0], yj[0], cost="euclidean")
    assert float(r_euc_far.sum()) < float(ot_rewards(yj[0], yj[0], cost="euclidean")[0].sum()) - 0.1
    with pytest.raises(ValueError, match="valid: cosine, euclidean"):
        ot_rewards(xj, yj, cost="l1")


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
