import jax
import jax.numpy as jnp
import numpy as np

from fish_jax.replay import nstep_window, replay_add, replay_init, replay_sample


def test_nstep_at_episode_end_bootstraps_from_last_frame():
    r = jnp.array([1.0, 2.0, 3.0, 4.0, 5.0])
    g = 0.9
    ret, disc, m = nstep_window(r, jnp.asarray(1), 3, g)
    np.testing.assert_allclose(float(ret), 2 + 0.9 * 3 + 0.81 * 4, rtol=1e-6)
    np.testing.assert_allclose(float(disc), 0.9 ** 3, rtol=1e-6)
    # Two steps before the end: only r_3, r_4 are summed, and the target bootstraps from o_5.
    ret, disc, m = nstep_window(r, jnp.asarray(3), 3, g)
    np.testing.assert_allclose(float(ret), 4 + 0.9 * 5, rtol=1e-6)
    np.testing.assert_allclose(float(disc), 0.81, rtol=1e-6)
    assert int(m) == 2
    ret, disc, m = nstep_window(r, jnp.asarray(4), 3, g)
    assert float(ret) == 5.0 and int(m) == 1


def test_sample_never_crosses_episode_end_and_wraps():
    t, d, a = 5, 2, 1
    buf = replay_init(3, t, d, a)
    for e in range(5):  # 5 episodes into capacity 3: wrap-around
        feats = jnp.stack([jnp.stack([jnp.full(d, 100.0 * e + s) for s in range(t + 1)])])
        base = feats[..., :1]
        rew = jnp.full((1, t), float(e))
        buf = replay_add(buf, feats, base, jnp.zeros((1, t, a)), rew)
    assert int(buf.size) == 3 and int(buf.insert) == 2
    stored = sorted({int(x) for x in np.asarray(buf.reward[:, 0])})
    assert stored == [2, 3, 4]
    b = replay_sample(buf, jax.random.PRNGKey(0), 512, 3, 0.99)
    ep = np.asarray(b.z[:, 0]) // 100
    step = np.asarray(b.z[:, 0]) % 100
    nxt_ep = np.asarray(b.next_z[:, 0]) // 100
    nxt_step = np.asarray(b.next_z[:, 0]) % 100
    assert (ep == nxt_ep).all()  # never another episode
    m = nxt_step - step
    assert ((m >= 1) & (m <= 3) & (nxt_step <= t)).all()
    assert (m[step == t - 1] == 1).all() and (m[step <= t - 3] == 3).all()
    np.testing.assert_allclose(np.asarray(b.reward), ep * sum(0.99 ** k for k in range(3)) * (m == 3)
                               + ep * (1 + 0.99) * (m == 2) + ep * (m == 1), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(b.discount), 0.99 ** m, rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(b.next_a_b[:, 0]), np.asarray(b.next_z[:, 0]))
