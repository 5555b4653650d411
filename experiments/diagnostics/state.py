"""The perception-free diagnostic as an adapter over `EnvFns` and `Demos`.

`python -m experiments.run --observation state` runs FISH's phase 2 on the env's
privileged state features (Env.state_features: the task's features and t / T) in place
of the BC encoder's: `state_observation` gives a non-rendering twin of the env whose
observations are those features and the demos' features (replayed) in place of their
pixels, and `TrainConfig(encoder="identity")` uses them as z as they are (no phase 1).
It tells whether the RL loop can learn a task when perception is not the limit.
"""
from __future__ import annotations

import jax.numpy as jnp

from envs import Env
from envs.demos import demo_state_features
from experiments.common import env_fns
from fish_jax.train import Demos, EnvFns


def state_observation(env: Env, demos) -> tuple[EnvFns, Demos]:
    """EnvFns whose obs are `env`'s privileged state features (nothing rendered) and Demos
    whose pixels are the demos' state features [N, T+1, F]."""
    blind = Env(env.task, image_size=env.image_size, frame_stack=env.frame_stack,
                solver_iterations=env.mj_model.opt.iterations, ls_iterations=env.mj_model.opt.ls_iterations,
                render=False)
    fns = env_fns(blind)._replace(obs=blind.state_features)
    return fns, Demos(pixels=jnp.asarray(demo_state_features(env, demos)), actions=jnp.asarray(demos.actions))


def state_overrides(env: Env) -> list[str]:
    """The config fields the state diagnostic sets: z = the features as they are, the OT
    reward and the agent on z with the paper's cosine cost, the task's own base, no BC
    (so none of BC's object or equivariance terms)."""
    return ["encoder=identity", "ot_features=z", "ot_cost=cosine", "agent_features=z",
            f"base={env.task.base_policy}", "bc_object_weight=0", "bc_equivariance_weight=0"]
