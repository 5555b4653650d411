"""The one-demo test bed: peg-in-cup with a single demonstration at the region's centre."""
import jax
import jax.numpy as jnp
import numpy as np

import envs
from tests.calibration import Stepper, expert_rollouts, replay_successes


def test_one_demo_task_is_calibrated_like_peg_in_cup():
    """The same scene and eval set; replaying the one demo fails almost everywhere, and the
    demo plus an oracle offset inside the guide mask, within the residual's reach,
    succeeds on every eval placement and on 50 sampled ones."""
    env = envs.make("peg_in_cup_one_demo")
    three = envs.make("peg_in_cup")
    np.testing.assert_array_equal(env.eval_placements, three.eval_placements)
    assert env.demo_placements.shape == (1, 2)
    assert np.linalg.norm(env.eval_placements - env.demo_placements, axis=-1).min() >= 0.02
    stepper = Stepper(env)
    demos = expert_rollouts(env, 0, stepper)[1]
    assert demos.success.all() and demos.pixels.shape[0] == 1
    both = jnp.concatenate([jnp.asarray(env.eval_placements), env.sample_placements(jax.random.PRNGKey(11), 50)])
    open_loop, oracle = replay_successes(stepper, demos, both)
    assert open_loop[:10].mean() <= 0.3 and open_loop[10:].mean() <= 0.3
    assert oracle.all()
