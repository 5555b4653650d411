"""Nothing privileged reaches the default recipe: garbage in the env's dense reward leaves
every training metric that does not report it unchanged, and the env's state features
have no way in (EnvFns has no field for them; the state diagnostic is an adapter that
replaces the observation, experiments.diagnostics.state)."""
import jax
import jax.numpy as jnp
import numpy as np

from experiments import common
from fish_jax.recipes import TaskFacts, make_config
from fish_jax.train import EnvFns, make_train

TINY = ["frames=60", "parallel_envs=3", "seed_frames=20", "bc_steps=3", "bc_batch=4",
        "ddpg.hidden=16", "ddpg.batch_size=8", "ddpg.critic_warmup=2"]


def test_default_recipe_ignores_the_privileged_functions(peg_env, peg_demos):
    cfg = make_config("fish", TaskFacts(), TINY)
    assert "state_features" not in EnvFns._fields
    fns = common.env_fns(peg_env)
    demos = common.as_train_demos(peg_demos)

    def train(poisoned):  # one program for both runs: the garbage switched on by a traced flag
        garbage = lambda s: jnp.where(poisoned, jnp.nan, fns.dense_reward(s))
        return make_train(fns._replace(dense_reward=garbage), demos, cfg).train(jax.random.PRNGKey(3))

    run = jax.jit(train)
    (_, real), (_, fake) = (jax.tree.map(np.asarray, run(jnp.asarray(p))) for p in (False, True))
    assert np.isnan(fake["rounds"]["train_final_dense"]).all()  # the garbage did arrive where it is reported
    assert real["rounds"]["updates"][-1] > 0  # updates ran, so the agent's path was exercised
    for name, value in real["rounds"].items():
        if "dense" not in name:
            np.testing.assert_array_equal(fake["rounds"][name], value, err_msg=name)
    np.testing.assert_array_equal(fake["base_eval_success"], real["base_eval_success"])
    np.testing.assert_array_equal(fake["bc_losses"], real["bc_losses"])
