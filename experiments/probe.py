"""Linear probe: do the BC encoder's features encode where the cup is relative to the peg?

    python -m experiments.probe --seed 0 --bc-steps 1500 --bc-pad 20

Rolls out the expert with a random constant xy bias per episode on random placements
(so relative positions vary), encodes every frame with the seed's cached BC encoder
(trained if missing) and fits a ridge readout from z to (cup - tip) xy on 120 episodes,
reporting the RMSE on the other 40 (pooled and per step) beside the RMSE of predicting
the training mean (the spread).
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))


def _ridge_squared_errors(x_tr, y_tr, x_te, y_te, lam):
    import numpy as np
    xm, ym = x_tr.mean(0), y_tr.mean(0)
    a = x_tr - xm
    w = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (y_tr - ym))
    return (((x_te - xm) @ w + ym - y_te) ** 2).sum(-1)  # squared error per test sample


def main(argv=None):
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs
    from envs.peg_in_cup import tip_position
    from experiments import common, pipeline
    from fish_jax.bc import BCPolicy
    from fish_jax.train import TrainConfig, make_train

    p = argparse.ArgumentParser(prog="python -m experiments.probe", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--bc-steps", type=int, default=pipeline.BC_STEPS["peg_in_cup"])
    p.add_argument("--bc-pad", type=int, default=pipeline.BC_PAD["peg_in_cup"])
    p.add_argument("--episodes", type=int, default=160)
    args = p.parse_args(argv)
    env = envs.make("peg_in_cup")
    demos = common.get_demos(env)
    fns = common.env_fns(env)
    cfg = TrainConfig(bc_steps=args.bc_steps, bc_pad=args.bc_pad).for_env(fns)
    program = make_train(fns, common.as_train_demos(demos), cfg)
    _, k_bc, _ = common.seed_keys([args.seed])
    bc = jax.tree.map(lambda x: x[0], pipeline.phase1(program, cfg, env, demos, [args.seed], k_bc,
                                                      common.DEFAULT_CACHE))
    model = BCPolicy(env.action_size, cfg.feature_dim)

    def episode(placement, bias):
        s = env.reset(jax.random.PRNGKey(0), placement)

        def body(s, _):
            a = jnp.clip(env.expert_action(s) + jnp.concatenate([bias, jnp.zeros(1)]), -1, 1)
            return env.step(s, a), (s.obs, placement - tip_position(s.data)[:2])

        return jax.lax.scan(body, s, None, length=env.episode_length)[1]

    n, t = args.episodes, env.episode_length
    placements = env.sample_placements(jax.random.PRNGKey(5), n)
    bias = jax.random.uniform(jax.random.PRNGKey(6), (n, 2), minval=-0.3, maxval=0.3)
    obs, rel = jax.jit(jax.vmap(episode))(placements, bias)
    z = jax.jit(lambda o: model.apply(bc, o.reshape((-1,) + o.shape[-3:]), method=BCPolicy.encode))(obs)
    z, rel = np.asarray(z).reshape(n, t, -1), np.asarray(rel)
    tr = int(n * 0.75)
    sq = _ridge_squared_errors(z[:tr].reshape(tr * t, -1), rel[:tr].reshape(tr * t, 2),
                       z[tr:].reshape(-1, z.shape[-1]), rel[tr:].reshape(-1, 2), 1.0)
    per_t = np.sqrt(sq.reshape(n - tr, t).mean(0))
    pooled = float(np.sqrt(sq.mean()))
    spread = float(np.sqrt(((rel[tr:] - rel[:tr].mean((0, 1))) ** 2).sum(-1).mean()))  # predict the mean
    print(f"BC {args.bc_steps} steps, pad {args.bc_pad}, seed {args.seed}: ridge readout of (cup - tip) xy from z, "
          f"pooled over steps: RMSE {pooled * 100:.2f} cm (spread {spread * 100:.2f} cm)")
    print("per step RMSE cm:", np.round(per_t * 100, 2).tolist())


if __name__ == "__main__":
    main()
