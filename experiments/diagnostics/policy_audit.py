"""Does the OT reward rank the trained policy's own rollouts?  (peg-in-cup)

    python -m experiments.diagnostics.policy_audit --run runs/peg_in_cup-fish [--checkpoint final]

The reward check and `experiments.diagnostics.near_miss` score the OT reward on the expert's and
the base policy's rollouts; phase 2 learns from the rollouts its own residual makes.
For each seed of a FISH run this rolls out the run's actor (and, for reference, the
untrained actor phase 2 starts from) with phase 2's exploration noise, `--draws` times
on each of `--placements` placements drawn from the task's region (never the eval
set), and reports per seed:
- success under the exploration noise;
- the OT return's pairwise accuracy: how often a success scores above a failure of
  the same placement (`near_miss.ranking_scores`);
- how often the rollout with the highest OT return succeeds, on placements whose
  rollouts have mixed outcomes (against their mean success: what ranking is worth);
- the Spearman correlation of OT return and final dense reward within a placement;
- where the failures that outscore a success of their placement end: the peg tip's
  horizontal offset from the cup (median |dx|, |dy|; y is the front camera's depth).
"""
from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".jax_cache")))


def audit_scores(returns, success, final_dense, tip_offset):
    """Scores of one seed's rollouts, arrays [placements, draws] (tip_offset [.., 2], m)."""
    import numpy as np

    from experiments.diagnostics.near_miss import ranking_scores
    from experiments.reward_check import spearman

    miss_cm = np.linalg.norm(tip_offset, axis=-1) * 100
    rank = ranking_scores(returns, success, miss_cm)
    mixed = [p for p in range(len(returns)) if 0 < success[p].sum() < success.shape[1]]
    top = [bool(success[p][np.argmax(returns[p])]) for p in mixed]
    rhos = [spearman(returns[p], final_dense[p]) for p in range(len(returns)) if np.std(final_dense[p]) > 0]
    above = []  # failures scoring above the lowest-scoring success of their placement
    for p in mixed:
        worst_win = returns[p][success[p]].min()
        above += [tip_offset[p][j] for j in np.where(~success[p] & (returns[p] > worst_win))[0]]
    above = np.abs(np.asarray(above)).reshape(-1, 2) * 100
    return {"success": float(success.mean()), "pairs": rank["pairs_all"], "pairwise": rank["pairwise_all"],
            "mixed_placements": len(mixed), "top_return_success": float(np.mean(top)) if top else float("nan"),
            "mixed_success": float(np.mean([success[p].mean() for p in mixed])) if mixed else float("nan"),
            "spearman_dense": float(np.mean(rhos)) if rhos else float("nan"),
            "outscoring_failures": len(above),
            "outscoring_abs_dx_cm": float(np.median(above[:, 0])) if len(above) else float("nan"),
            "outscoring_abs_dy_cm": float(np.median(above[:, 1])) if len(above) else float("nan")}


def main(argv=None):
    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs
    from envs.tasks.peg_in_cup import tip_position
    from experiments import common, pipeline
    from fish_jax.ddpg import DDPGConfig
    from fish_jax.train import TrainConfig, make_train

    p = argparse.ArgumentParser(prog="python -m experiments.diagnostics.policy_audit", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="a finished FISH run's --out directory")
    p.add_argument("--checkpoint", default="final", choices=("final", "latest"))
    p.add_argument("--placements", type=int, default=24)
    p.add_argument("--draws", type=int, default=8, help="noisy rollouts per placement")
    p.add_argument("--cache-dir", default=None)
    args = p.parse_args(argv)

    with open(os.path.join(args.run, "config.json")) as f:
        record = json.load(f)
    if record.get("method") != "fish" or record.get("task") != "peg_in_cup":
        raise SystemExit(f"error: {args.run} is not a FISH run on peg_in_cup")
    names = {f.name for f in dataclasses.fields(TrainConfig)} - {"ddpg"}
    cfg = TrainConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in record.items() if k in names},
                      ddpg=DDPGConfig(**record["ddpg"]))
    env = envs.make("peg_in_cup")
    demos = common.get_demos(env, None, args.cache_dir or common.DEFAULT_CACHE)
    here = {"demos": common.demos_digest(demos), "demos_source": common.demos_source(env, None, demos)}
    if not pipeline.same_demos(record, here):  # its encoders are its own (phase-1 checkpoint)
        raise SystemExit(f"error: {args.run} was made with other demos")
    fns, train_demos = common.train_inputs(env, demos, cfg)
    program = make_train(fns, train_demos, cfg)
    seeds = record["seeds"]
    _, k_bc, k_rl = common.seed_keys(seeds)
    bc = pipeline.run_encoders(os.path.join(args.run, "checkpoints", "phase1"), program, k_bc)
    start, ctx = jax.jit(jax.vmap(program.init))(k_rl, bc)
    trained, _ = common.load_tree(os.path.join(args.run, "checkpoints", args.checkpoint), start)

    placements = env.sample_placements(jax.random.PRNGKey(1234), args.placements)
    repeated = jnp.repeat(placements, args.draws, 0)

    def rollouts(ctx, actor, rng):
        ep = program.rollout(ctx, actor, repeated, rng)
        final = ep["final_state"]
        offset = jax.vmap(tip_position)(final.data)[:, :2] - final.placement
        return program.rewards(ctx, ep).sum(-1), ep["success"] > 0, ep["dense"][:, -1], offset

    run = jax.jit(jax.vmap(rollouts))
    rngs = jax.vmap(lambda k: jax.random.fold_in(k, 99))(k_rl)
    shape = (args.placements, args.draws)
    results = {}
    for name, actor in (("untrained", start.agent.actor), (args.checkpoint, trained.agent.actor)):
        out = [np.asarray(x) for x in run(ctx, actor, rngs)]
        results[name] = []
        for i, s in enumerate(seeds):
            ret, suc, dense, off = (x[i].reshape(shape + x.shape[2:]) for x in out)
            sc = {"seed": s, **audit_scores(ret, suc, dense, off)}
            results[name].append(sc)
            print(f"{name:9s} actor, seed {s}: success {sc['success']:.2f}; pairwise {sc['pairwise']:.3f} "
                  f"({sc['pairs']} pairs); top-return rollout succeeds {sc['top_return_success']:.2f} on "
                  f"{sc['mixed_placements']} mixed placements (their mean {sc['mixed_success']:.2f}); "
                  f"Spearman with dense {sc['spearman_dense']:.2f}; {sc['outscoring_failures']} failures "
                  f"outscore a success (median |dx| {sc['outscoring_abs_dx_cm']:.1f}, |dy| "
                  f"{sc['outscoring_abs_dy_cm']:.1f} cm)")
    with open(os.path.join(args.run, f"policy_audit_{args.checkpoint}.json"), "w") as f:
        json.dump(results, f, indent=2)
    return results


if __name__ == "__main__":
    main()
