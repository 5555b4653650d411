"""Batched Cholesky on CPU (`envs.cpu_cholesky`): the same factors as LAPACK's, and two
batched factorisations at once no longer hang XLA:CPU's thread pool."""
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np

import envs  # noqa: F401  (installs the lowering)

_TWO_AT_ONCE = textwrap.dedent("""
    import numpy as np, jax, jax.numpy as jnp
    {install}
    rng = np.random.default_rng(0)
    a = rng.normal(size=(320, 22, 22)).astype(np.float32)
    spd = a @ a.transpose(0, 2, 1) + 22 * np.eye(22, dtype=np.float32)

    @jax.jit
    def two(x, y):  # two independent batched factorisations per step, as in MJX's step
        def body(c, _):
            return c, jnp.linalg.cholesky(c[0]).sum() + jnp.linalg.cholesky(c[1]).sum()
        return jax.lax.scan(body, (x, y), None, length=30)[1]

    print(bool(jnp.isfinite(two(spd, 2 * spd)).all()))
""")


def _spd(batch, n=22, seed=0):
    a = np.random.default_rng(seed).normal(size=(batch, n, n)).astype(np.float32)
    return a @ a.transpose(0, 2, 1) + n * np.eye(n, dtype=np.float32)


def test_batched_factors_equal_lapacks_one_matrix_at_a_time():
    spd = _spd(96)
    batched = np.asarray(jax.jit(jnp.linalg.cholesky)(spd.reshape(8, 12, 22, 22))).reshape(96, 22, 22)
    single = jax.jit(jnp.linalg.cholesky)
    each = np.stack([np.asarray(single(m)) for m in spd])
    assert np.array_equal(batched, each)
    np.testing.assert_allclose(batched, np.linalg.cholesky(spd.astype(np.float64)), atol=2e-5)


def test_vmap_and_grad_pass_through():
    spd = jnp.asarray(_spd(4, n=5))
    g = jax.grad(lambda x: jax.vmap(jnp.linalg.cholesky)(x).sum())(spd)
    assert g.shape == spd.shape and bool(jnp.isfinite(g).all())


def test_two_batched_factorisations_at_once_return():
    code = _TWO_AT_ONCE.format(install="import envs")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "True"
