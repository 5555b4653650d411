"""Bottle cap's calibration: the expert, the replayed demo's misses and the oracle offset
within the guided joints, physics against MuJoCo C, the camera against MuJoCo's renderer,
the turn in pixels, a last stroke that stops short, bounded random actions, the success
test and the dense reward."""
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.tasks import bottle_cap as bc
from envs.tasks import hand
from tests.calibration import (Stepper, assert_random_bound_actions_stay_finite, c_replay, expert_rollouts,
                               renderer_agreement, replay_successes)


@pytest.fixture(scope="module")
def cap_env():
    return envs.make("bottle_cap")


@pytest.fixture(scope="module")
def stepper(cap_env):
    return Stepper(cap_env)


@pytest.fixture(scope="module")
def expert_batch(cap_env, stepper):
    """The expert on the eval placements, 20 sampled ones and the demos'."""
    return expert_rollouts(cap_env, 20, stepper)


@pytest.fixture(scope="module")
def expert_runs(expert_batch):
    return expert_batch[0]


@pytest.fixture(scope="module")
def cap_demos(expert_batch):
    return expert_batch[1]


def test_task_facts(cap_env):
    assert cap_env.action_size == 16 and cap_env.episode_length == 48
    assert cap_env.demo_placements.shape == (1, 2) and cap_env.eval_placements.shape == (10, 2)
    assert cap_env.task.base_policy == "openloop" and cap_env.task.seed_frames == 200
    assert cap_env.guide_mask.sum() == 3 and cap_env.semi_guide_mask.sum() == 12
    opt = cap_env.mj_model.opt  # one Cholesky factorisation at a time (cube flip's XML comment)
    assert opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    assert cap_env.mj_model.npair == 2 * bc.N_TABS + 2  # capsule pairs only: the stroking links
    gap = np.linalg.norm(cap_env.eval_placements - cap_env.demo_placements[0], axis=1).min()
    assert gap >= 2 * bc.TOLERANCE - 1e-6


def test_validation_placements_are_far_from_the_validation_demo(cap_env):
    from experiments.diagnostics.sweep import validation_placements
    placements = validation_placements(cap_env)
    evals = cap_env.eval_placements
    assert np.linalg.norm(placements[:, None] - evals[None], axis=-1).min() >= cap_env.task.validation_distance

    def gap(demos):  # along x, across the stroke
        return np.abs(placements[:, None, 0] - np.asarray(demos)[None, :, 0]).min(1)
    assert gap(cap_env.demo_placements).max() < bc.TOLERANCE  # the replay's own band
    assert gap(cap_env.task.validation_demo_placements).min() >= 2 * bc.TOLERANCE


def test_expert_turns_every_eval_cap(cap_env, expert_runs, cap_demos):
    _, states, actions = expert_runs
    assert bool(states.success[:10, -1].all())
    assert float(states.success[10:, -1].mean()) >= 0.9
    assert float(jnp.abs(actions).max()) <= 1.0
    assert cap_demos.success.all()


def finger_offset(placement, demo_placement, t):
    """The oracle's offset from the demo's servo targets after step t: the expert's targets
    for this placement less the demo's (the guide mask keeps the middle finger's abduction
    and two proximal flexions)."""
    return bc.joint_targets(placement, t) - bc.joint_targets(demo_placement, t)


def test_open_loop_misses_and_the_oracle_offset_fixes_it(cap_env, cap_demos, stepper):
    sampled = cap_env.sample_placements(jax.random.PRNGKey(11), 30)
    both = jnp.concatenate([jnp.asarray(cap_env.eval_placements), sampled])
    open_loop, oracle = replay_successes(stepper, cap_demos, both, finger_offset)
    assert open_loop[:10].mean() <= 0.3
    assert 0.2 <= open_loop[10:].mean() < 0.9  # it turns the caps near its demo's
    assert oracle[:10].all() and oracle[10:].mean() >= 0.9


def _place_bottle(d, placement):
    d.qpos[bc._BOTTLE_QPOS:bc._BOTTLE_QPOS + 2] = placement


def test_mjx_matches_mujoco_c(cap_env, expert_runs):
    """The MJX expert's actions replayed in MuJoCo C: the joints follow the same path to
    0.02 rad over the whole episode (strokes included; 0.011 measured), the cap turns within
    2 degrees of MJX's (0.04 measured), and C turns it far enough too."""
    for k in (0, 6):
        placement, actions = np.asarray(expert_runs[0][k]), np.asarray(expert_runs[2][k])
        states = jax.tree.map(lambda x: x[k], expert_runs[1])
        _, qpos = c_replay(cap_env, placement, actions, _place_bottle)
        np.testing.assert_allclose(np.asarray(states.data.qpos[:, :hand.N_JOINTS]),
                                   qpos[:, :hand.N_JOINTS], atol=0.02)
        mjx_turn = float(states.data.qpos[-1, bc._CAP_QPOS])
        assert abs(qpos[-1, bc._CAP_QPOS] - mjx_turn) < np.radians(2.0)
        assert qpos[-1, bc._CAP_QPOS] >= bc.TURNED


def test_camera_matches_mujoco_renderer(cap_env):
    """Random joint poses and cap turns, the bottle over the region."""
    rng = np.random.default_rng(2)
    m = cap_env.mj_model
    lo, hi = m.jnt_range[:hand.N_JOINTS, 0], m.jnt_range[:hand.N_JOINTS, 1]
    qs = [np.concatenate([rng.uniform(lo, hi), rng.uniform(bc.REGION_LOW, bc.REGION_HIGH), [rng.uniform(0, 2 * np.pi)]])
          for _ in range(10)]
    scores = renderer_agreement(m, qs, cap_env.camera)
    assert scores.min() >= 0.97, scores


def _red_centroid(frame):
    """The mean pixel of the red tab (the camera looks along +y: columns run along x)."""
    f = np.asarray(frame, np.int32)
    rows, cols = np.nonzero((f[..., 0] > 150) & (f[..., 0] - f[..., 1] > 80) & (f[..., 0] - f[..., 2] > 80))
    return np.array([rows.mean(), cols.mean()]), len(rows)


def test_the_turn_shows_in_pixels(cap_demos):
    """The red tab starts on the cap's -x side, pointing at the finger, and ends three quarters
    of a turn on, pointing along +y: its pixels move right (towards +x) and up."""
    for pix in cap_demos.pixels:
        (r0, c0), n0 = _red_centroid(pix[0])
        (r1, c1), n1 = _red_centroid(pix[-1])
        assert n0 >= 3 and n1 >= 3
        assert c1 - c0 > 2 and r1 < r0


def test_a_last_stroke_that_stops_short_is_not_a_turn(cap_env, stepper):
    """The expert's last stroke held after two of its five steps: the tab is let go some
    20 degrees short of its quarter turn (MuJoCo C: 245 degrees)."""
    p = jnp.asarray(cap_env.demo_placements[0])
    stop = bc.APPROACH_STEPS + (bc.N_STROKES - 1) * bc.CYCLE + bc.DOWN_STEPS + 2

    def policy(s):
        goal = bc.joint_targets(p, jnp.minimum(s.t, stop).astype(jnp.float32))
        return jnp.clip((goal - s.data.ctrl) / cap_env.task.step_size, -1, 1)

    states = jax.tree.map(lambda x: x[0], stepper.rollout(policy, p[None])[0])
    turn = float(states.data.qpos[-1, bc._CAP_QPOS])
    assert not bool(states.success[-1])
    assert np.radians(180.0) < turn < bc.TURNED  # two strokes done, the third cut short


def test_random_bound_actions_stay_finite(stepper):
    assert_random_bound_actions_stay_finite(stepper)


def test_dense_reward_and_success_from_the_turn():
    task = bc.BottleCap()

    def data(degrees):
        return SimpleNamespace(qpos=jnp.zeros(bc._CAP_QPOS + 1).at[bc._CAP_QPOS].set(np.radians(degrees)))

    assert float(task.dense_reward(None, data(270.0), None)) == pytest.approx(0.0, abs=1e-6)
    assert float(task.dense_reward(None, data(300.0), None)) == pytest.approx(0.0, abs=1e-6)
    assert float(task.dense_reward(None, data(0.0), None)) == pytest.approx(-1.0, abs=1e-6)
    assert float(task.dense_reward(None, data(135.0), None)) == pytest.approx(-0.5, abs=1e-6)
    assert bool(task.success(None, data(255.0), None)) and bool(task.success(None, data(290.0), None))
    assert not bool(task.success(None, data(245.0), None))  # a near miss
    assert not bool(task.success(None, data(-270.0), None))  # turned the other way
