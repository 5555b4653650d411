"""Near-miss probe: does the OT return rank a success above a near miss on the same placement?

    python -m experiments.diagnostics.near_miss --seed 0

The reward check's pairwise accuracy compares the expert with the base policy, whose
misses are far; what phase 2 must tell apart late in training is a peg that goes in
from one that lands on the rim 2-3 cm off.  Here the scripted expert steers, on random
placements (never the evaluation set), for the cup displaced by a radius from 0 to 4 cm
in a random direction, so its rollouts end inserted (up to about 2 cm the wall's round
top funnels the peg in) or on the rim.  The OT return of each rollout is computed with
several views of the same frames:

- `pixels`: the task's OT recipe on the seed's cached BC encoder (trained if missing);
- `state, relative`: the privileged relative state (tip height, tip - cup offset, t / T),
  the OT features with which phase 2 matched the oracle reward (ARCHITECTURE.md, "What
  the OT reward must see");
- `state, all 8`: all the privileged features, absolute places included, with which
  phase 2 stalled at the pixels' level.

Per view it reports the pairwise accuracy over (success, failure) pairs of one
placement, the same over near misses only (failures that end within 2.5 cm of the
cup's axis), the mean over placements of the Spearman correlation between the return
and minus the final distance, and per frame (approach and insertion) the Spearman
correlation between the frame's reward and the oracle reward's (`--reward oracle`, the
task's privileged dense reward) across the rollouts of one placement: the per-frame
signal the critic learns from.
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".jax_cache")))

RADII_CM = (0.0, 0.5, 1.0, 1.5, 1.8, 2.1, 2.4, 2.7, 3.0, 4.0)
NEAR_MISS_CM = 2.5
PHASES = {"approach": range(5, 13), "insertion": range(13, 21)}  # frames o_{t+1} of steps 4-11, 12-19


def ranking_scores(returns, success, miss_cm, near_cm: float = NEAR_MISS_CM) -> dict:
    """returns, success, miss_cm: [placements, rollouts] -> pairwise accuracies and Spearman (NumPy)."""
    import numpy as np
    from experiments.reward_check import spearman
    out = {}
    for name, fail_ok in (("all", lambda m: np.ones_like(m, bool)), ("near", lambda m: m < near_cm)):
        wins, pairs = 0.0, 0
        for r, s, m in zip(returns, success, miss_cm):
            good, bad = r[s], r[~s & fail_ok(m)]
            wins += float((good[:, None] > bad[None]).sum() + 0.5 * (good[:, None] == bad[None]).sum())
            pairs += good.size * bad.size
        out[f"pairwise_{name}"] = wins / pairs if pairs else float("nan")
        out[f"pairs_{name}"] = pairs
    out["spearman"] = float(np.nanmean([spearman(r, -m) for r, m in zip(returns, miss_cm)]))
    return out


def per_frame_agreement(frame_rewards, oracle, phases=PHASES) -> dict:
    """frame_rewards, oracle: [placements, rollouts, frames] -> per phase, the mean over its
    frames and the placements of the Spearman correlation across one placement's rollouts."""
    import numpy as np
    from experiments.reward_check import spearman
    return {ph: float(np.nanmean([[spearman(r[:, t], o[:, t]) for t in steps]
                                  for r, o in zip(frame_rewards, oracle)])) for ph, steps in phases.items()}


def main(argv=None):
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs
    from envs.demos import demo_state_features
    from envs.tasks.peg_in_cup import tip_position
    from experiments import common, pipeline
    from fish_jax.bc import BCPolicy
    from fish_jax.ot import ot_rewards
    from fish_jax.recipes import make_config
    from fish_jax.train import bc_policy, make_ot_view, make_train, roles_for

    p = argparse.ArgumentParser(prog="python -m experiments.diagnostics.near_miss", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=0, help="BC encoder seed (cached)")
    p.add_argument("--placements", type=int, default=24)
    args = p.parse_args(argv)

    env = envs.make("peg_in_cup")
    demos = common.get_demos(env)
    fns = common.env_fns(env)
    cfg = make_config("fish", common.task_facts(env)).for_env(fns)
    program = make_train(fns, common.as_train_demos(demos), cfg)
    _, k_bc, _ = common.seed_keys([args.seed])
    bc = jax.tree.map(lambda x: x[0], pipeline.phase1(program, cfg, env, demos, [args.seed], k_bc,
                                                      common.DEFAULT_CACHE))
    model = bc_policy(cfg, env.action_size)
    encode = jax.jit(lambda px: model.apply(bc, px, method=BCPolicy.encode))

    n, radii = args.placements, jnp.asarray(RADII_CM) / 100.0
    placements = env.sample_placements(jax.random.PRNGKey(31), n)
    angles = jax.random.uniform(jax.random.PRNGKey(32), (n, len(RADII_CM)), maxval=2 * jnp.pi)
    offsets = radii[None, :, None] * jnp.stack([jnp.cos(angles), jnp.sin(angles)], -1)

    def episode(placement, offset):
        states, _ = env.rollout(lambda s: env.task.expert_action(env.mjx_model, s.data, placement + offset, s.t),
                                placement)
        last = jax.tree.map(lambda x: x[-1], states)
        miss = jnp.linalg.norm(tip_position(last.data)[:2] - placement)
        return states.obs, jax.vmap(env.state_features)(states), jax.vmap(env.dense_reward)(states), last.success, miss

    obs, state, oracle, success, miss = jax.jit(jax.vmap(jax.vmap(episode, (None, 0)), (0, 0)))(placements, offsets)
    z = encode(obs.reshape((-1,) + obs.shape[-3:])).reshape(obs.shape[:3] + (-1,))
    demo_z = jax.vmap(encode)(jnp.asarray(demos.pixels))
    demo_state = jnp.asarray(demo_state_features(env, demos))

    relative_t = np.array([2, 5, 6, 7])  # tip height, tip - cup offset (decimetres), t / T
    roles = roles_for(cfg, demo_z, z[:, 0, 0], jnp.asarray(demos.pixels), obs[:, 0, 0])  # first frames: these rollouts'
    views = {"pixels": (make_ot_view(cfg, roles), z, demo_z),
             # docs/ot-features.md: phase 2 with these as the OT features reached 1.00 on validation,
             "state, relative": (lambda f: f[..., relative_t], state, demo_state),
             # with all 8 (absolute places too) 0.68-0.70, the pixels' level.
             "state, all 8": (lambda f: f, state, demo_state)}

    success, miss_cm = np.asarray(success), 100 * np.asarray(miss)
    oracle = np.asarray(oracle)  # [n, R, T+1]: the task's dense reward per frame (privileged)
    print(f"seed {args.seed}: {n} placements x radii {RADII_CM} cm; "
          f"{success.mean():.2f} of rollouts succeed; final miss of the failures "
          f"{np.percentile(miss_cm[~success], [10, 50, 90]).round(2)} cm (10/50/90%)")
    for name, (view, feats, demo_feats) in views.items():
        demo_view = view(demo_feats)
        frame_r = np.asarray(jax.jit(jax.vmap(jax.vmap(
            lambda f: ot_rewards(view(f), demo_view, cost=cfg.ot_cost,
                                 epsilon=cfg.ot_epsilon)[0])))(feats))  # [n, R, T+1]
        ret = frame_r[..., 1:].sum(-1)
        s = ranking_scores(ret, success, miss_cm)
        # The return's spread between inserted and near-miss rollouts, in units of its own
        # spread across placements for inserted ones: how loudly the reward says "missed".
        near = ~success & (miss_cm < NEAR_MISS_CM)
        gap = (ret[success].mean() - ret[near].mean()) / max(ret[success].std(), 1e-9) if near.any() else np.nan
        print(f"  {name:16s} pairwise {s['pairwise_all']:.3f} ({s['pairs_all']} pairs), near misses "
              f"{s['pairwise_near']:.3f} ({s['pairs_near']}), Spearman {s['spearman']:.3f}; "
              f"mean return inserted {ret[success].mean():.3f}, near miss {ret[near].mean():.3f} "
              f"(gap {gap:.2f} x the inserted ones' std)")
        # Per frame: does r_t rank the rollouts of one placement as the oracle reward does
        # (the tip's horizontal distance from the cup's axis plus its height above the goal)?
        per_frame = per_frame_agreement(frame_r, oracle)
        print(f"  {'':16s} per-frame Spearman with the oracle reward: "
              + ", ".join(f"{ph} {v:.3f}" for ph, v in per_frame.items()))
        # Mean return per aimed radius, minus the on-target one's, over placements.
        print(f"  {'':16s} per radius: " + " ".join(f"{d:+.3f}" for d in ret.mean(0) - ret[:, 0].mean())
              + f"; success per radius: " + " ".join(f"{x:.2f}" for x in success.mean(0)))


if __name__ == "__main__":
    main()
