"""Does the OT reward rank successful rollouts above failed ones?  (The paper's OT-reward figure.)

On the same placements: the expert's rollout, the base policy's, and base rollouts
perturbed by constant offsets inside the guide mask.  Pairwise accuracy = how often a
successful rollout's OT return beats a failed one's on the same placement; Spearman
rank correlation of the OT return with minus the final distance to the goal.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs import Env
from fish_jax import base as base_lib
from fish_jax.bc import BCPolicy
from fish_jax.ot import ot_rewards
from fish_jax.train import TrainConfig, bc_policy, make_ot_view, roles_for


def spearman(a, b) -> float:
    """Spearman rank correlation of two 1-d arrays (ties ranked by position)."""
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


N_PLACEMENTS, N_PERTURBED = 8, 6  # placements per check; perturbed base rollouts per placement


def rollouts_per_check(n_placements: int = N_PLACEMENTS, n_perturbed: int = N_PERTURBED) -> int:
    """Rollouts one check runs: the expert's, the base's and the perturbed ones, per placement."""
    return n_placements * (2 + n_perturbed)


def make_reward_check(env: Env, demo_pixels, demo_actions, config: TrainConfig, *, n_placements: int = N_PLACEMENTS,
                      n_perturbed: int = N_PERTURBED):
    """Returns check(bc_params, rng) -> dict of arrays (one jitted program; vmappable over params).
    `config` gives the BC model (`bc_policy`), the VINN base's k, the OT reward's view and cost,
    and the residual's reach (`ddpg.offset_scale`), which bounds the perturbing offsets.

    Each frame is encoded once, as the rollout reaches it (the base reads the features, the
    OT reward keeps them), and every rollout is in one flat batch."""
    model = bc_policy(config, env.action_size)
    knn_k, ot_cost, offset_scale = config.knn_k, config.ot_cost, config.ddpg.offset_scale
    mask = jnp.asarray(env.guide_mask)
    demo_pixels, demo_actions = jnp.asarray(demo_pixels), jnp.asarray(demo_actions)
    T, A = env.episode_length, env.action_size

    def check(bc_params, rng):
        enc = lambda px: model.apply(bc_params, px, method=BCPolicy.encode)
        demo_feats = jax.vmap(enc)(demo_pixels)
        keys, values = base_lib.demo_keys_values(demo_feats, demo_actions)
        kp, ko = jax.random.split(rng)
        placements = env.sample_placements(kp, n_placements)
        # keypoint roles as in training: the demos and first frames at other placements (these)
        first = jax.vmap(lambda p: env.reset(jax.random.PRNGKey(0), p).obs)(placements)
        view = make_ot_view(config, roles_for(config, demo_feats, enc(first), demo_pixels, first))
        demo_view = view(demo_feats)
        offsets = jax.random.uniform(ko, (n_placements, n_perturbed, A), minval=-1, maxval=1)
        offsets = offsets * mask * offset_scale * jnp.linspace(0.3, 1.0, n_perturbed)[None, :, None]

        def run(placement, expert, offset):  # one episode: the expert's, or the base's plus an offset
            s0 = env.reset(jax.random.PRNGKey(0), placement)

            def body(s, _):
                z = enc(s.obs[None])[0]
                a_b = jnp.clip(base_lib.knn_lwr(z, keys, values, knn_k) + offset, -1, 1)
                return env.step(s, jnp.where(expert, env.expert_action(s), a_b)), (z, s.obs)

            last, (feats, obs) = jax.lax.scan(body, s0, None, length=T)
            feats = jnp.concatenate([feats, enc(last.obs[None])], 0)
            r, _ = ot_rewards(view(feats), demo_view, cost=ot_cost, epsilon=config.ot_epsilon)
            obs = jnp.concatenate([obs, last.obs[None]], 0)
            return r[1:].sum(), last.success, -env.dense_reward(last), obs[::4]

        # per placement: the expert's rollout, the base's, then the perturbed base's; one flat batch
        k = 2 + n_perturbed
        offs = jnp.concatenate([jnp.zeros((n_placements, 2, A)), offsets], 1).reshape(-1, A)
        expert = jnp.tile(jnp.arange(k) == 0, n_placements)
        flat = jax.vmap(run)(jnp.repeat(placements, k, 0), expert, offs)
        ret, succ, dist, frames = (x.reshape((n_placements, k) + x.shape[1:]) for x in flat)
        return {"ot_return": ret, "success": succ, "final_distance": dist, "frames": frames}

    return check


def summarize(result) -> dict:
    """Pairwise accuracy and rank correlation from one check's arrays (NumPy)."""
    ret, succ, dist = (np.asarray(result[k]) for k in ("ot_return", "success", "final_distance"))
    wins, pairs = 0.0, 0
    for i in range(ret.shape[0]):
        s, f = ret[i][succ[i]], ret[i][~succ[i]]
        if len(s) and len(f):
            wins += float((s[:, None] > f[None, :]).sum() + 0.5 * (s[:, None] == f[None, :]).sum())
            pairs += len(s) * len(f)
    return {"pairwise_accuracy": wins / pairs if pairs else float("nan"), "pairs": pairs,
            "spearman_return_vs_neg_distance": spearman(ret.ravel(), -dist.ravel()),
            "success_rate_of_rollouts": float(succ.mean())}


def plot(result, path: str, placement: int = 0) -> None:
    """Rollouts of one placement sorted by OT return, a few frames each, coloured by return."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ret = np.asarray(result["ot_return"][placement])
    succ = np.asarray(result["success"][placement])
    frames = np.asarray(result["frames"][placement])  # [K, F, H, W, C]
    order = np.argsort(-ret)
    k, f = frames.shape[:2]
    fig, axes = plt.subplots(k, f, figsize=(1.3 * f, 1.3 * k), squeeze=False)
    cmap = plt.get_cmap("viridis")
    lo, hi = ret.min(), ret.max() + 1e-9
    for row, i in enumerate(order):
        for col in range(f):
            ax = axes[row, col]
            ax.imshow(frames[i, col, ..., -3:])
            ax.set_xticks([]), ax.set_yticks([])
            for sp in ax.spines.values():
                sp.set_color(cmap((ret[i] - lo) / (hi - lo)))
                sp.set_linewidth(3)
        axes[row, 0].set_ylabel(f"{ret[i]:.2f}\n{'success' if succ[i] else 'fail'}", fontsize=7)
    fig.suptitle("rollouts sorted by OT return (row label: return, outcome)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
