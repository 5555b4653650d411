"""Development sweeps on *validation* placements (never the fixed evaluation set).

    python -m experiments.diagnostics.sweep --reward oracle ddpg.actor_lr=1e-5 ddpg.std=0.3

Loads the cached phase-1 encoders (runs BC if missing), trains FISH with the given
FIELD=VALUE overrides of the recipe (as `experiments.run --set`) on validation seeds
(100 and up by default, disjoint from the reported 0..4) and prints per-round metrics,
with the periodic evaluation on 20 placements drawn uniformly from the task's region by
a fixed generator (seed 2027), each at least the task's `validation_distance` (peg-in-cup:
2 cm) from every fixed evaluation placement.  A task whose placements that far from the
evaluation set all lie near its demos' (bagel flip) names other demo placements for
validation (`Task.validation_demo_placements`); the sweep records its demos there.
Recipe choices are made here, then reported with `experiments.run` on the fixed set.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from types import SimpleNamespace

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".jax_cache")))

VALIDATION_SEED = 2027
VALIDATION_SEEDS = "100,101"  # training seeds disjoint from the reported ones (0..4)


def validation_env(task: str, task_demos: bool = False, **kw):
    """The task's env with its demos at `Task.validation_demo_placements` where it has them
    (unless `task_demos`), as validation records them."""
    import numpy as np

    import envs
    from envs.tasks import REGISTRY
    task_cls = REGISTRY.get(task)  # an unknown name is envs.make's error
    demos = None if task_demos or task_cls is None else task_cls().validation_demo_placements
    env = envs.make(task, **kw, **({} if demos is None else {"demo_placements": np.asarray(demos)}))
    if demos is not None:
        print(f"validation demos at {np.round(env.demo_placements, 3).tolist()} (the task's validation_demo_placements)")
    return env


def validation_placements(env, n=20, generator_seed=VALIDATION_SEED):
    """n placements drawn uniformly from the task's region by a fixed generator, each at
    least the task's `validation_distance` from every fixed evaluation placement (rejection sampling)."""
    import numpy as np
    rng = np.random.default_rng(generator_seed)
    low, high = env.task.placement_low, env.task.placement_high
    evals = np.asarray(env.eval_placements)
    min_distance = env.task.validation_distance
    out = []
    for _ in range(1000 * n):
        p = rng.uniform(low, high)
        if np.linalg.norm(evals - p, axis=-1).min() >= min_distance:
            out.append(p)
            if len(out) == n:
                return np.stack(out)
    raise ValueError(f"could not draw {n} placements {min_distance} m from every evaluation placement")


DISTANCE_BANDS_CM = (0, 4, 6, 8, 12)


def mean_by_distance(placements, demo_placements, values):
    """{"lo-hi": [mean of `values`, count]} by each placement's distance from the nearest demo's
    (`values`: one per placement, e.g. its success)."""
    import numpy as np
    d = 100 * np.linalg.norm(placements[:, None] - demo_placements[None], axis=-1).min(1)
    out = {}
    for lo, hi in zip(DISTANCE_BANDS_CM[:-1], DISTANCE_BANDS_CM[1:]):
        sel = (d >= lo) & (d < hi)
        if sel.any():
            out[f"{lo}-{hi}"] = [float(values[sel].mean()), int(sel.sum())]
    return out


def main(argv=None):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from experiments import common, pipeline
    from fish_jax.train import make_train

    p = argparse.ArgumentParser(prog="python -m experiments.diagnostics.sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="peg_in_cup")
    p.add_argument("--recipe", default="fish")
    p.add_argument("--seeds", default=VALIDATION_SEEDS)
    p.add_argument("--reward", default="ot", choices=("ot", "oracle"))
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--observation", default="pixels", choices=("pixels", "state"),
                   help="state: privileged features in place of the encoder (no phase 1), to tell "
                        "an RL-loop limit from a perception limit (experiments.diagnostics.state)")
    p.add_argument("--image-size", type=int, default=84, help="pixels per side")
    p.add_argument("--placements", type=int, default=20, help="validation placements (default: %(default)s)")
    p.add_argument("--placement-seed", type=int, default=VALIDATION_SEED,
                   help="their generator's seed (default: %(default)s)")
    p.add_argument("--task-demos", action="store_true",
                   help="record the demos at the task's own placements, not its validation_demo_placements")
    p.add_argument("--log", default=None, help="append a JSON line with the result here")
    p.add_argument("overrides", nargs="*", help="FIELD=VALUE, dotted for DDPG's fields (as experiments.run --set)")
    args = p.parse_args(argv)
    env = validation_env(args.task, args.task_demos, image_size=args.image_size)
    demos = common.get_demos(env)
    seeds = [int(s) for s in args.seeds.split(",") if s]
    try:
        cfg = pipeline.build_config(SimpleNamespace(
            recipe=args.recipe, method="fish", observation=args.observation,
            overrides=[f"frames={args.frames}", f"reward={args.reward}"] + args.overrides), env)
    except ValueError as e:
        p.error(str(e))
    fns, train_demos = common.train_inputs(env, demos, cfg)
    fns = fns._replace(eval_placements=validation_placements(env, args.placements, args.placement_seed))
    program = make_train(fns, train_demos, cfg)
    cfg = cfg.for_env(fns)
    keys, k_bc, k_rl = common.seed_keys(seeds)
    if cfg.encoder == "identity":  # no phase 1: the same (empty) params for every seed
        bc_params, init = {}, jax.vmap(program.init, in_axes=(0, None))
    else:
        bc_params = pipeline.phase1(program, cfg, env, demos, seeds, k_bc, common.DEFAULT_CACHE)
        init = jax.vmap(program.init)
    t0 = time.time()
    carry, ctx = jax.jit(init)(k_rl, bc_params)
    base = jax.jit(jax.vmap(lambda c: program.evaluate(c, None, jnp.asarray(fns.eval_placements))))(ctx)
    _, m = jax.jit(jax.vmap(lambda c, x: program.rounds(c, x, cfg.rounds)))(carry, ctx)
    m = jax.tree.map(np.asarray, m)
    print(f"{args.overrides} reward={args.reward} seeds={seeds}  base val success "
          f"{np.asarray(base['success']).mean():.2f}  [{time.time() - t0:.0f} s]")
    for r in range(cfg.rounds):
        print(f"  round {r:2d} frames {int(m['frames'][0, r]):5d}  val " +
              " ".join(f"{v:.2f}" for v in m["eval_success"][:, r]) +
              f"  train {m['train_success'][:, r].mean():.2f}  offset {m['mean_abs_offset'][:, r].mean():.3f}"
              f"  eval_offset {m['eval_offset'][:, r].mean():.3f}  return {m['episode_return'][:, r].mean():.3f}"
              f"  closs {np.nanmean(m['critic_loss'][:, r]):.3f}")
    final = m["eval_success"][:, -1]
    last3 = m["eval_success"][:, -3:].mean()
    print(f"final val success {final.mean():.2f} per seed {final.tolist()}  mean of last 3 rounds {last3:.2f}")
    by_distance = mean_by_distance(np.asarray(fns.eval_placements), np.asarray(env.task.demo_placements),
                                      m["eval_success_per_placement"][:, -1].mean(0))
    print("final val success by distance from the nearest demo's placement: " +
          ", ".join(f"{band} cm {v:.2f} ({n})" for band, (v, n) in by_distance.items()))
    if args.log:
        with open(args.log, "a") as f:
            f.write(json.dumps({"task": args.task, "recipe": args.recipe, "overrides": args.overrides, "reward": args.reward, "seeds": seeds,
                                "observation": args.observation,
                                "base_val_success": float(np.asarray(base["success"]).mean()),
                                "bc": {"steps": cfg.bc_steps, "pad": cfg.bc_pad, "encoder": cfg.encoder, "aux": cfg.bc_aux_weight},
                                "ot": {"features": cfg.ot_features, "cost": cfg.ot_cost, "dims": cfg.ot_dims},
                                "agent": cfg.agent_features, "base": cfg.base,
                                **({"image_size": env.image_size} if env.image_size != 84 else {}),
                                "placements": [args.placements, args.placement_seed],
                                "demo_placements": np.asarray(env.demo_placements).tolist(),
                                "final": final.tolist(), "last3": float(last3), "by_distance": by_distance,
                                "frames": int(m["frames"][0, -1]),
                                "final_per_placement": m["eval_success_per_placement"][:, -1].mean(0).round(3).tolist(),
                                "curve": m["eval_success"].mean(0).tolist()}) + "\n")


if __name__ == "__main__":
    main()
