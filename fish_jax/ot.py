"""Optimal-transport rewards: Sinkhorn between rollout and demo features.

r_t = -sum_j P_tj C_tj with the cosine cost C, uniform marginals, absolute epsilon and
a fixed number of Sinkhorn iterations.  With several demos the one with the highest
total reward is used.  The cost matrices of all demos come from one matmul of the
rollout's features against all demos' frames; the norms divide afterwards.

Two solvers give the same plan (tests: both against POT to 1e-4):
- "scaling" (default): Sinkhorn-Knopp matrix scaling in float32, stabilised by
  absorbing the scalings into log-domain potentials every `ABSORB_EVERY` iterations
  (Schmitzer 2019), starting from potentials that make the kernel's largest entry in
  every row and column 1.  Between absorptions an iteration is two small mat-vecs, so
  a call does 10 exponentials of the cost matrix instead of ott-jax's 200 log-sum-exps.
- "ott": ott-jax's `Sinkhorn` on a precomputed cost `Geometry` (min == max
  iterations, a `lax.scan`), the log-domain reference; about 4x slower here.
Both unroll, so gradients flow through the iterations.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from ott.geometry import geometry
from ott.problems.linear import linear_problem
from ott.solvers.linear import sinkhorn

EPSILON = 0.01
N_ITERS = 100
ABSORB_EVERY = 10
SOLVERS = ("scaling", "ott")
COSTS = ("cosine", "euclidean")


def _dots(x: jax.Array, y: jax.Array) -> jax.Array:
    """x_i . y_j for x [T, D], y [..., T', D] -> [..., T, T'].

    One [T, D] x [D, N T'] matmul on x as it lies: an einsum straight to [..., T, T']
    made XLA transpose the (vmapped) rollout features first, which cost more than the
    product itself (bench, T = 25: cost 2.7 -> 1.1 ms for 64 x 3 pairs).
    """
    d = x @ y.reshape(-1, y.shape[-1]).T  # [T, N T']
    return jnp.moveaxis(d.reshape(x.shape[0], *y.shape[:-1]), 0, -2)


def cosine_cost(x: jax.Array, y: jax.Array) -> jax.Array:
    """C_ij = 1 - cos(x_i, y_j) for x [T, D], y [..., T', D] -> [..., T, T']."""
    nx = jnp.linalg.norm(x, axis=-1) + 1e-8
    ny = jnp.linalg.norm(y, axis=-1) + 1e-8
    return 1.0 - _dots(x, y) / (nx[:, None] * ny[..., None, :])


def euclidean_cost(x: jax.Array, y: jax.Array) -> jax.Array:
    """C_ij = ||x_i - y_j|| for x [T, D], y [..., T', D] -> [..., T, T']."""
    sq = jnp.sum(x * x, -1)[:, None] + jnp.sum(y * y, -1)[..., None, :] - 2.0 * _dots(x, y)
    return jnp.sqrt(jnp.maximum(sq, 1e-12))


_COST_FNS = {"cosine": cosine_cost, "euclidean": euclidean_cost}


def sinkhorn_plan(cost: jax.Array, *, epsilon: float = EPSILON, n_iters: int = N_ITERS,
                  solver: str = "scaling") -> jax.Array:
    """Entropic OT plan [T, T'] for a cost matrix with uniform marginals (fixed iterations)."""
    if solver == "scaling":
        return _scaling_plan(cost, epsilon, n_iters)
    if solver != "ott":
        raise ValueError(f"unknown solver {solver!r}; valid: {', '.join(SOLVERS)}")
    geom = geometry.Geometry(cost_matrix=cost, epsilon=epsilon)
    solver = sinkhorn.Sinkhorn(min_iterations=n_iters, max_iterations=n_iters, inner_iterations=1,
                               threshold=-1.0, implicit_diff=None)  # unrolled: grads through the scan
    out = solver(linear_problem.LinearProblem(geom))
    return out.matrix


def _scaling_plan(cost, eps, n_iters):
    t, s = cost.shape
    a, b = jnp.full(t, 1.0 / t), jnp.full(s, 1.0 / s)
    f = cost.min(1)
    g = (cost - f[:, None]).min(0)

    def absorb(_, fg):
        f, g = fg
        kernel = jnp.exp((f[:, None] + g[None] - cost) / eps)

        def scale(_, uv):
            u, _v = uv
            v = b / (kernel.T @ u)
            return a / (kernel @ v), v

        u, v = jax.lax.fori_loop(0, ABSORB_EVERY, scale, (jnp.ones(t), jnp.ones(s)))
        return f + eps * jnp.log(u), g + eps * jnp.log(v)

    rounds, rest = divmod(n_iters, ABSORB_EVERY)
    if rest:
        raise ValueError(f"n_iters must be a multiple of {ABSORB_EVERY}, got {n_iters}")
    f, g = jax.lax.fori_loop(0, rounds, absorb, (f, g))
    return jnp.exp((f[:, None] + g[None] - cost) / eps)


def ot_rewards(agent_feats: jax.Array, expert_feats: jax.Array, *, epsilon: float = EPSILON,
               n_iters: int = N_ITERS, solver: str = "scaling", cost: str = "cosine"):
    """Per-frame OT rewards of one rollout against the best of N demos.

    agent_feats [T, D], expert_feats [N, T', D] (or [T', D]) -> (rewards [T], best_demo int).
    cost: "cosine" (the paper's) or "euclidean". Unscaled: multiply by the auto reward
    scale outside.
    """
    if cost not in _COST_FNS:
        raise ValueError(f"unknown OT cost {cost!r}; valid: {', '.join(COSTS)}")
    if expert_feats.ndim == 2:
        expert_feats = expert_feats[None]
    costs = _COST_FNS[cost](agent_feats, expert_feats)  # [N, T, T']
    plans = jax.vmap(lambda c: sinkhorn_plan(c, epsilon=epsilon, n_iters=n_iters, solver=solver))(costs)
    rewards = -jnp.sum(plans * costs, axis=-1)  # [N, T]
    best = jnp.argmax(rewards.sum(-1))
    return rewards[best], best


def auto_reward_scale(first_returns: jax.Array, target: float = 10.0) -> jax.Array:
    """FISH's auto reward scale: target / |mean unscaled episode return| of the first online round."""
    return target / jnp.maximum(jnp.abs(jnp.mean(first_returns)), 1e-8)
