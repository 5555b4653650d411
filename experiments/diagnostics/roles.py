"""Are a seed's keypoint roles right?  The roles a run reads, checked against the state.

    python -m experiments.diagnostics.roles --seeds 100,101,102
    python -m experiments.diagnostics.roles --task peg_in_cup_one_demo --seeds 100-112

For each seed, builds the run's context as `make_train` does (its cached BC encoder, the
demos' and the first online round's first frames: fish_jax.relational.keypoint_roles)
and rolls the scripted expert out on validation placements (experiments.diagnostics.sweep,
never the evaluation ones).  On every frame it fits, across placements, a linear map
from the cup's xy to the object keypoints' weighted centroid in the image, and from the
peg tip's xyz to the robot keypoints' centroid, and prints each fit's R^2 and the worst
step's R^2 for the object (object keypoints that leave the cup during the episode show
as a worst step well below 1), and the RMS error, in cm, of the cup's xy fitted affinely
from the object centroid, overall and by the placement's distance from the demos;
`--detail` adds the keypoints that track the cup best and those nearest the object's
location at the first frames (what BC's object term trains and its roles read).
A diagnostic (privileged state): it chooses nothing in a run.  Peg-in-cup's tasks only
(it reads the cup's placement and the peg's tip).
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
    from envs.tasks.peg_in_cup import tip_position
    from experiments import common, pipeline
    from experiments.diagnostics.sweep import mean_by_distance, validation_placements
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
    p.add_argument("--detail", action="store_true", help="also the keypoints that track the cup best alone")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="recipe overrides")
    args = p.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    env = envs.make(args.task)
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

    def episode(placement):
        s = env.reset(jax.random.PRNGKey(0), placement)

        def body(s, _):
            a = env.task.expert_action(env.mjx_model, s.data, placement, s.t)
            return env.step(s, a), (s.obs, tip_position(s.data))

        return jax.lax.scan(body, s, None, length=env.episode_length)[1]

    obs, tip = jax.jit(jax.vmap(episode))(placements)  # [P, T, ...], [P, T, 3]
    at = np.asarray(first_frame_object_keypoints(obs[:, 0]))  # [P, 2]: the object at each first frame
    tip = np.asarray(tip)
    cup = np.asarray(placements)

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
    print("seed  object R2 (all / worst step)  cup from it (cm)  robot R2  object keypoints (weight)")
    rows = []
    for i, seed in enumerate(seeds):
        roles, obj, rob, kp = jax.tree.map(np.asarray, roles_and_points(jax.tree.map(lambda x: x[i], bc), k_rl[i], obs))
        n_p, n_t = obj.shape[:2]
        steps = [_r2(cup, obj[:, t]) for t in range(n_t)]
        obj_r2 = _r2(np.repeat(cup, n_t, 0), obj.reshape(-1, 2))  # placement-major, like obj
        rob_r2 = _r2(tip.reshape(-1, 3), rob.reshape(-1, 2))
        err = 100 * _fit_errors(obj.reshape(-1, 2), np.repeat(cup, n_t, 0)).reshape(n_p, n_t)  # cm, per frame
        cup_cm = float(np.sqrt((err ** 2).mean()))  # how well the object centroid locates the cup
        bands = mean_by_distance(cup, np.asarray(env.task.demo_placements), np.sqrt((err ** 2).mean(1)))
        top = np.argsort(-roles.object)[:4]
        names = ", ".join(f"{k} ({roles.object[k]:.2f})" for k in top if roles.object[k] > 0.01)
        rows.append(dict(seed=seed, object_r2=obj_r2, object_r2_worst_step=min(steps),
                         worst_step=int(np.argmin(steps)), robot_r2=rob_r2, cup_rmse_cm=cup_cm, cup_rmse_cm_by_distance=bands))
        print(f"{seed:4d}  {obj_r2:9.3f} / {min(steps):.3f} (step {int(np.argmin(steps)):2d})   "
              f"{cup_cm:10.2f}      {rob_r2:8.3f}  {names}", flush=True)
        print("      cup from the object centroid, RMS by distance from the nearest demo's placement: " +
              ", ".join(f"{band} cm {v:.2f} ({n})" for band, (v, n) in bands.items()))
        if args.detail:  # the keypoints that track the cup best on their own, with their object weights
            each = [(_r2(np.repeat(cup, n_t, 0), kp[:, :, k].reshape(-1, 2)), k) for k in range(kp.shape[2])]
            print("      the 6 keypoints that track the cup best alone: " + ", ".join(
                f"{k} {r:.3f} (w {roles.object[k]:.2f}, spread {kp[:, :, k].std((0, 1)).sum():.3f})" for r, k in sorted(each, reverse=True)[:6]))
            px = np.sqrt(((kp[:, 0] - at[:, None]) ** 2).sum(-1).mean(0)) / keypoint_pixel(obs.shape[-2])  # [K]
            print("      the 4 keypoints nearest the object at these placements' first frames (RMS px, as BC's object "
                  "term reads it): " + ", ".join(f"{k} {px[k]:.2f} (w {roles.object[k]:.2f})" for k in np.argsort(px)[:4]))
    return rows


if __name__ == "__main__":
    main()
