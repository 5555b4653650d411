"""Batched Cholesky factorisations on CPU, one matrix at a time.

jaxlib 0.10's LAPACK Cholesky kernel splits a large enough batch into chunks on XLA:CPU's
intra-op thread pool and waits for them from inside that pool. Two such factorisations
running at once (MJX factorises the mass matrix, the Newton solver's Hessian and the
implicit integrator's matrix, and a program holds several rollouts) can take every thread
of a two-core pool and wait forever for chunks no thread is left to run: a vmapped batch
of 64 hand episodes hung this way (docs/cube-flip.md). `install()` lowers a batched
Cholesky on CPU as a loop of single-matrix LAPACK calls, which never split, so each
factor is the same LAPACK computation as before, bit for bit.
"""
from __future__ import annotations

import math

from jax import lax
from jax._src.interpreters import mlir
from jax._src.lax import linalg as _linalg

_lapack_lowering = _linalg._cholesky_cpu_lowering


def _one_at_a_time(x):
    n = x.shape[-1]
    flat = x.reshape((math.prod(x.shape[:-2]), n, n))
    return lax.map(_linalg.cholesky_p.bind, flat).reshape(x.shape)


def _lowering(ctx, operand):
    aval, = ctx.avals_in
    if len(aval.shape) == 2 or math.prod(aval.shape[:-2]) <= 1:
        return _lapack_lowering(ctx, operand)
    return mlir.lower_fun(_one_at_a_time, multiple_results=False)(ctx, operand)


def install() -> None:
    """Lower `cholesky_p` on CPU with `_lowering` (idempotent; programs compiled after)."""
    mlir.register_lowering(_linalg.cholesky_p, _lowering, platform="cpu")
