"""Optimal-transport rewards: Sinkhorn (ott-jax) between rollout and demo features.

r_t = -sum_j P_tj C_tj with the cosine cost C, uniform marginals, absolute epsilon and
a fixed number of Sinkhorn iterations (min == max iterations, so ott-jax runs a
`lax.scan`, which stays fast under `vmap`).  With several demos the one with the
highest total reward is used.  The cost matrices of all demos are built in one
batched matmul on unit-normalised features and handed to ott-jax as a `Geometry`, so
the solver never recomputes costs (this, not the solver, is what batching buys).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from ott.geometry import geometry
from ott.problems.linear import linear_problem
from ott.solvers.linear import sinkhorn

EPSILON = 0.01
N_ITERS = 100


def cosine_cost(x: jax.Array, y: jax.Array) -> jax.Array:
    """C_ij = 1 - cos(x_i, y_j) for x [T, D], y [..., T', D] -> [..., T, T']."""
    xn = x / (jnp.linalg.norm(x, axis=-1, keepdims=True) + 1e-8)
    yn = y / (jnp.linalg.norm(y, axis=-1, keepdims=True) + 1e-8)
    return 1.0 - jnp.einsum("td,...sd->...ts", xn, yn)


def sinkhorn_plan(cost: jax.Array, *, epsilon: float = EPSILON, n_iters: int = N_ITERS) -> jax.Array:
    """Entropic OT plan [T, T'] for a cost matrix with uniform marginals (ott-jax, fixed iterations)."""
    geom = geometry.Geometry(cost_matrix=cost, epsilon=epsilon)
    solver = sinkhorn.Sinkhorn(min_iterations=n_iters, max_iterations=n_iters, inner_iterations=1,
                               threshold=-1.0, implicit_diff=None)  # unrolled: grads through the scan
    out = solver(linear_problem.LinearProblem(geom))
    return out.matrix


def ot_rewards(agent_feats: jax.Array, expert_feats: jax.Array, *, epsilon: float = EPSILON,
               n_iters: int = N_ITERS):
    """Per-frame OT rewards of one rollout against the best of N demos.

    agent_feats [T, D], expert_feats [N, T', D] (or [T', D]) -> (rewards [T], best_demo int).
    Unscaled: multiply by the auto reward scale outside.
    """
    if expert_feats.ndim == 2:
        expert_feats = expert_feats[None]
    cost = cosine_cost(agent_feats, expert_feats)  # [N, T, T']
    plans = jax.vmap(lambda c: sinkhorn_plan(c, epsilon=epsilon, n_iters=n_iters))(cost)
    rewards = -jnp.sum(plans * cost, axis=-1)  # [N, T]
    best = jnp.argmax(rewards.sum(-1))
    return rewards[best], best


def auto_reward_scale(first_returns: jax.Array, target: float = 10.0) -> jax.Array:
    """FISH's auto reward scale: target / |mean unscaled episode return| of the first online round."""
    return target / jnp.maximum(jnp.abs(jnp.mean(first_returns)), 1e-8)
