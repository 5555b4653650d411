"""Linear probe: do the BC encoder's features say where the cup is relative to the peg
at the steps where the residual must correct it?

    python -m experiments.diagnostics.probe --seed 0            # the task's BC recipe
    python -m experiments.diagnostics.probe --seed 0 --encoder dense --bc-pad 20

Rolls out the expert steering for a displaced goal (the cup plus a uniform offset of up
to +-4 cm per axis, the size of VINN's error) on random placements, so that in the
insertion phase the tip sits off the cup by a known amount.  Encodes every frame with
the seed's cached BC encoder (trained if missing) and fits ridge readouts from z to
(cup - tip) xy, the tip's xy and the cup's xy, separately for the approach (steps 4-11,
where a residual can still steer) and the insertion (steps 12-19): 120 episodes to fit,
30 to choose the ridge weight, 50 to report RMSE, beside the RMSE of predicting the mean
(the spread), and for (cup - tip) the fraction of test frames whose readout errs by less
than the cup's clearance (inner radius minus the peg's; a rough ceiling on the success of
a policy that steers by it).
With BC's remaining-motion head (`--bc-aux`), it also reports that head's own
prediction, unfitted: the predicted remaining motion's xy times the action's step size,
against the same (cup - tip) xy on the same 50 test episodes.
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".jax_cache")))


def _ridge_squared_errors(x_tr, y_tr, x_te, y_te, lam):
    import numpy as np
    xm, ym = x_tr.mean(0), y_tr.mean(0)
    a = x_tr - xm
    w = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (y_tr - ym))
    return ((x_te - xm) @ w + ym - y_te) ** 2  # squared error per test sample and output (fitted apart)


def main(argv=None):
    import jax
    import numpy as np

    import envs
    from envs.tasks.peg_in_cup import INNER_RADIUS, PEG_RADIUS, tip_position
    from experiments import common, pipeline
    from fish_jax.bc import BCPolicy
    from fish_jax.encoder import HEADS
    from fish_jax.recipes import make_config
    from fish_jax.train import bc_policy, make_train

    clearance = INNER_RADIUS - PEG_RADIUS  # how far off the cup's axis the peg still goes in
    p = argparse.ArgumentParser(prog="python -m experiments.diagnostics.probe", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--bc-steps", type=int, default=None, help="default: the task's recipe")
    p.add_argument("--bc-pad", type=int, default=None, help="default: the task's recipe")
    p.add_argument("--encoder", default=None, choices=HEADS, help="default: the task's recipe")
    p.add_argument("--bc-aux", type=float, default=None, help="default: the task's recipe")
    p.add_argument("--shadows", action="store_true", help="render the lights' shadows (demos and BC remade)")
    p.add_argument("--image-size", type=int, default=84, help="pixels per side")
    p.add_argument("--episodes", type=int, default=200)
    args = p.parse_args(argv)
    env = envs.make("peg_in_cup", shadows=args.shadows, image_size=args.image_size)
    demos = common.get_demos(env)
    fns = common.env_fns(env)
    given = dict(bc_steps=args.bc_steps, bc_pad=args.bc_pad, encoder=args.encoder, bc_aux_weight=args.bc_aux)
    cfg = make_config("fish", common.task_facts(env),
                      [f"{k}={v}" for k, v in given.items() if v is not None]).for_env(fns)
    program = make_train(fns, common.as_train_demos(demos), cfg)
    _, k_bc, _ = common.seed_keys([args.seed])
    bc = jax.tree.map(lambda x: x[0], pipeline.phase1(program, cfg, env, demos, [args.seed], k_bc,
                                                      common.DEFAULT_CACHE))
    model = bc_policy(cfg, env.action_size)

    def episode(placement, offset):
        s = env.reset(jax.random.PRNGKey(0), placement)

        def body(s, _):
            a = env.task.expert_action(env.mjx_model, s.data, placement + offset, s.t)
            return env.step(s, a), (s.obs, tip_position(s.data)[:2])

        return jax.lax.scan(body, s, None, length=env.episode_length)[1]

    n = args.episodes
    placements = env.sample_placements(jax.random.PRNGKey(5), n)
    offsets = jax.random.uniform(jax.random.PRNGKey(6), (n, 2), minval=-0.04, maxval=0.04)
    obs, tip = jax.jit(jax.vmap(episode))(placements, offsets)
    z = jax.jit(lambda o: model.apply(bc, o.reshape((-1,) + o.shape[-3:]), method=BCPolicy.encode))(obs)
    z, tip = np.asarray(z).reshape(n, env.episode_length, -1), np.asarray(tip)
    cup = np.broadcast_to(np.asarray(placements)[:, None], tip.shape)
    head = None
    if model.remaining_head:
        rem = jax.jit(lambda f: model.apply(bc, f, method=BCPolicy.remaining_from_features))(z)
        head = env.task.step_size * np.asarray(rem)[..., :2]
    fit, val = int(n * 0.6), int(n * 0.75)
    flat = lambda x: x.reshape(-1, x.shape[-1])
    rmse = lambda sq: float(np.sqrt(sq.mean()))
    lams = [10.0 ** k for k in range(-3, 3)]
    print(f"BC {cfg.bc_steps} steps, pad {cfg.bc_pad}, {cfg.encoder} head, aux {cfg.bc_aux_weight:g}, "
          f"seed {args.seed}: ridge readouts from z, RMSE")
    for target, ys in (("cup - tip", cup - tip), ("tip", tip), ("cup", cup)):
        for name, steps in (("approach", slice(4, 12)), ("insertion", slice(12, env.episode_length))):
            zs, rs = z[:, steps], ys[:, steps]
            val_err = [rmse(_ridge_squared_errors(flat(zs[:fit]), flat(rs[:fit]), flat(zs[fit:val]),
                                                  flat(rs[fit:val]), lam).sum(-1)) for lam in lams]
            lam = lams[int(np.argmin(val_err))]
            sq = _ridge_squared_errors(flat(zs[:val]), flat(rs[:val]), flat(zs[val:]), flat(rs[val:]), lam)
            test, per_axis = rmse(sq.sum(-1)), [rmse(sq[:, ax]) for ax in (0, 1)]
            spread = rmse(((rs[val:] - rs[:val].mean((0, 1))) ** 2).sum(-1))  # predict the mean
            # A policy that steers by this readout misses the cup whenever it errs by more
            # than the clearance, so this fraction is a rough ceiling on its success.
            within = float(np.mean(np.sqrt(sq.sum(-1)) < clearance))
            print(f"  {target} xy, {name} (steps {steps.start}-{steps.stop - 1}): RMSE {test * 100:.2f} cm "
                  f"(x {per_axis[0] * 100:.2f}, y {per_axis[1] * 100:.2f}; "
                  f"predicting the mean: {spread * 100:.2f} cm; ridge weight {lam:g})"
                  + ("" if target != "cup - tip" else
                     f"; within the clearance ({clearance * 100:.1f} cm): {within:.2f} of frames")
                  + ("" if head is None or target != "cup - tip" else
                     f"; remaining-motion head {rmse(((head[val:, steps] - rs[val:]) ** 2).sum(-1)) * 100:.2f} cm"))


if __name__ == "__main__":
    main()
