"""Are a seed's keypoint roles right?  The roles a run reads, checked against the state.

    python -m experiments.diagnostics.roles --seeds 100,101,102
    python -m experiments.diagnostics.roles --task peg_in_cup_one_demo --seeds 100-112

For each seed, builds the run's context (with the demos validation records,
`Task.validation_demo_placements` where the task has them) as `make_train` does (its cached BC encoder, the
demos' and the first online round's first frames: fish_jax.relational.keypoint_roles)
and rolls the scripted expert out on validation placements (experiments.diagnostics.sweep,
never the evaluation ones).  On every frame it fits, across placements, a linear map
from the object's xy (`Task.object_position`: the cup's or the lock's placement, the
bagel's centre as it moves) to the object keypoints' weighted centroid in the image, and
from the tool's tip xyz to the robot keypoints' centroid, and prints each fit's R^2 and
the worst step's R^2 for the object (object keypoints that leave the object during the
episode show as a worst step well below 1), and the RMS error, in mm, of the object's xy
fitted affinely from the object centroid, overall and by the placement's distance from
the demos; `--detail` adds the keypoints that track the object best and those nearest
the object's location at the first frames (what BC's object term trains and its roles
read).  It also prints how far the relation the OT reward reads drifts with the
placement at the last step, where the expert has put the tool on the object at every
placement: the robot-minus-object centroid's pixels per mm of the object's placement
(0 for a relational view; the object's own rate beside it), and under `--detail` the same
rate for each of the heaviest robot keypoints (a keypoint on the robot moves at the
object's rate there).  A diagnostic (privileged state): it chooses nothing in a run.  The
arm's tasks (it reads the gantry's tip).
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".jax_cache")))


def _affine_residuals(x, y):
    """Residuals of a least-squares affine fit of y [n, d] on x [n, e] (y's units)."""
    import numpy as np
    a = np.concatenate([x, np.ones((len(x), 1))], 1)
    return y - a @ np.linalg.lstsq(a, y, rcond=None)[0]


def _r2(x, y):
    """R^2 of a least-squares affine fit of y [n, d] on x [n, e], pooled over d."""
    res = _affine_residuals(x, y)
    spread = ((y - y.mean(0)) ** 2).sum()
    return 1.0 - float((res ** 2).sum() / spread) if spread > 1e-8 * len(y) else 0.0  # a still point tracks nothing


def _fit_errors(x, y):
    """Per-sample error norms of a least-squares affine fit of y [n, d] on x [n, e] (y's units)."""
    import numpy as np
    return np.sqrt((_affine_residuals(x, y) ** 2).sum(1))


def _px_per_mm(placements, y, image_size):
    """Image pixels per mm of the placement [2 (placement x, y), 2 (image x, y)]: the slopes
    of an affine fit of points y [P, 2] (image units, [-1, 1]) on placements [P, >= 2] (m)."""
    import numpy as np
    a = np.concatenate([1000 * placements[:, :2], np.ones((len(placements), 1))], 1)
    return np.linalg.lstsq(a, y, rcond=None)[0][:2] * image_size / 2


def parse_seeds(text: str) -> list[int]:
    """'3', '100,101' or '100-112' -> a list of seeds."""
    if "-" in text:
        lo, hi = (int(v) for v in text.split("-"))
        return list(range(lo, hi + 1))
    return [int(v) for v in text.split(",")]


def main(argv=None):
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs
    from envs.tasks.gantry import tip_position
    from experiments import common, pipeline
    from experiments.diagnostics.sweep import mean_by_distance, validation_env, validation_placements
    from fish_jax.bc import BCPolicy
    from fish_jax.recipes import make_config
    from fish_jax.object_location import first_frame_object_keypoints, keypoint_pixel
    from fish_jax.relational import _keypoints, keypoint_roles
    from fish_jax.train import bc_policy, make_train

    p = argparse.ArgumentParser(prog="python -m experiments.diagnostics.roles", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="peg_in_cup", choices=sorted(envs.TASKS))
    p.add_argument("--seeds", default="100,101,102", help="a list '100,101' or a range '100-112'")
    p.add_argument("--placements", type=int, default=30, help="validation placements for the expert")
    p.add_argument("--placement-seed", type=int, default=4242, help="their generator's seed")
    p.add_argument("--roles-from", default="run", choices=("run", "demos"),
                   help="run: as a run reads them (the default); demos: the demos' frames alone")
    p.add_argument("--detail", action="store_true", help="also the keypoints that track the object best alone")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="recipe overrides")
    args = p.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    env = validation_env(args.task)
    if args.roles_from == "demos" and len(env.task.demo_placements) < 2:
        p.error(f"--roles-from demos needs two or more demos; {args.task} has {len(env.task.demo_placements)}")
    demos = common.get_demos(env)
    fns = common.env_fns(env)
    cfg = make_config("fish", common.task_facts(env), args.set)
    program = make_train(fns, common.as_train_demos(demos), cfg)
    cfg = cfg.for_env(fns)
    _, k_bc, k_rl = common.seed_keys(seeds)
    bc = pipeline.phase1(program, cfg, env, demos, seeds, k_bc, common.DEFAULT_CACHE)
    placements = jnp.asarray(validation_placements(env, args.placements, args.placement_seed))
    model = bc_policy(cfg, env.action_size)

    px_per_mm = lambda y: _px_per_mm(np.asarray(placements), y, obs.shape[-2])

    def episode(placement):
        s = env.reset(jax.random.PRNGKey(0), placement)

        def body(s, _):
            a = env.task.expert_action(env.mjx_model, s.data, placement, s.t)
            where = env.task.object_position(env.mjx_model, s.data, placement)
            return env.step(s, a), (s.obs, tip_position(s.data), where)

        return jax.lax.scan(body, s, None, length=env.episode_length)[1]

    obs, tip, where = jax.jit(jax.vmap(episode))(placements)  # [P, T, ...], [P, T, 3], [P, T, 2]
    at = np.asarray(first_frame_object_keypoints(obs[:, 0]))  # [P, 2]: the object at each first frame
    tip, where = np.asarray(tip), np.asarray(where)
    flat = where.reshape(-1, 2)  # placement-major, like the keypoints below

    @jax.jit
    def roles_and_points(bc_params, k_run, obs):
        _, ctx = program.init(k_run, bc_params)
        # "demos": the demos' frames alone (needs 2+ demos), from the features the context holds
        roles = keypoint_roles(ctx.demo_feats) if args.roles_from == "demos" else ctx.roles
        z = model.apply(bc_params, obs.reshape((-1,) + obs.shape[-3:]), method=BCPolicy.encode)
        kp = _keypoints(z.reshape(obs.shape[:2] + z.shape[-1:]))  # [P, T, K, 2]
        obj = jnp.einsum("ptkd,k->ptd", kp, roles.object)
        rob = jnp.einsum("ptkd,k->ptd", kp, roles.robot)
        return roles, obj, rob, kp

    print(f"{args.task}: roles of the fish recipe on {len(placements)} validation placements, expert rollouts")
    print("seed  object R2 (all / worst step)  object from it (mm)  robot R2  object keypoints (weight)")
    rows = []
    for i, seed in enumerate(seeds):
        roles, obj, rob, kp = jax.tree.map(np.asarray, roles_and_points(jax.tree.map(lambda x: x[i], bc), k_rl[i], obs))
        n_p, n_t = obj.shape[:2]
        steps = [_r2(where[:, t], obj[:, t]) for t in range(n_t)]
        obj_r2 = _r2(flat, obj.reshape(-1, 2))
        rob_r2 = _r2(tip.reshape(-1, 3), rob.reshape(-1, 2))
        err = 1000 * _fit_errors(obj.reshape(-1, 2), flat).reshape(n_p, n_t)  # mm, per frame
        object_mm = float(np.sqrt((err ** 2).mean()))  # how well the object centroid locates the object
        bands = mean_by_distance(np.asarray(placements), np.asarray(env.task.demo_placements),
                                 np.sqrt((err ** 2).mean(1)))
        top = np.argsort(-roles.object)[:4]
        names = ", ".join(f"{k} ({roles.object[k]:.2f})" for k in top if roles.object[k] > 0.01)
        drift, object_rate = px_per_mm(rob[:, -1] - obj[:, -1]), px_per_mm(obj[:, -1])
        rows.append(dict(seed=seed, object_r2=obj_r2, object_r2_worst_step=min(steps),
                         worst_step=int(np.argmin(steps)), robot_r2=rob_r2, object_rmse_mm=object_mm,
                         object_rmse_mm_by_distance=bands, relation_drift_px_per_mm=drift.tolist()))
        print(f"{seed:4d}  {obj_r2:9.3f} / {min(steps):.3f} (step {int(np.argmin(steps)):2d})   "
              f"{object_mm:10.2f}         {rob_r2:8.3f}  {names}", flush=True)
        print("      the object from the object centroid, RMS (mm) by distance from the nearest demo's placement: " +
              ", ".join(f"{band} cm {v:.2f} ({n})" for band, (v, n) in bands.items()))
        fmt = lambda m: f"x ({m[0, 0]:+.2f}, {m[0, 1]:+.2f}), y ({m[1, 0]:+.2f}, {m[1, 1]:+.2f})"
        print(f"      the relation at the last step, image (x, y) px per mm of the placement's x and y: {fmt(drift)} "
              f"(the object itself: {fmt(object_rate)})")
        if args.detail:  # the heaviest robot keypoints' rates at the last step
            print("      the heaviest robot keypoints at the last step, px per mm of the placement: " + "; ".join(
                f"{k} (w {roles.robot[k]:.2f}) {fmt(px_per_mm(kp[:, -1, k]))}" for k in np.argsort(-roles.robot)[:6]))
        if args.detail:  # the keypoints that track the object best on their own, with their object weights
            per_step = 1000 * np.stack([_fit_errors(obj[:, t], where[:, t]) for t in range(n_t)], 1)  # mm [P, T]
            print("      the object from the centroid fitted per step, RMS (mm) at each step: " +
                  " ".join(f"{v:.1f}" for v in np.sqrt((per_step ** 2).mean(0))))
            each = [(_r2(flat, kp[:, :, k].reshape(-1, 2)), k) for k in range(kp.shape[2])]
            print("      the 6 keypoints that track the object best alone: " + ", ".join(
                f"{k} {r:.3f} (w {roles.object[k]:.2f}, spread {kp[:, :, k].std((0, 1)).sum():.3f})" for r, k in sorted(each, reverse=True)[:6]))
            px = np.sqrt(((kp[:, 0] - at[:, None]) ** 2).sum(-1).mean(0)) / keypoint_pixel(obs.shape[-2])  # [K]
            print("      the 4 keypoints nearest the object at these placements' first frames (RMS px, as BC's object "
                  "term reads it): " + ", ".join(f"{k} {px[k]:.2f} (w {roles.object[k]:.2f})" for k in np.argsort(px)[:4]))
    return rows


if __name__ == "__main__":
    main()
