"""Cube flip's calibration: the expert, the replayed demo's misses and the oracle offset
within the guided joints, physics against MuJoCo C, the camera against MuJoCo's renderer,
the flip in pixels, a push that stops short, bounded random actions, the success test and
the dense reward."""
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.tasks import cube_flip as cf
from envs.tasks import hand
from tests.calibration import (Stepper, assert_random_bound_actions_stay_finite, c_replay, expert_rollouts,
                               renderer_agreement, replay_successes)


@pytest.fixture(scope="module")
def cube_env():
    return envs.make("cube_flip")


@pytest.fixture(scope="module")
def stepper(cube_env):
    return Stepper(cube_env)


@pytest.fixture(scope="module")
def expert_batch(cube_env, stepper):
    """The expert on the eval placements, 20 sampled ones and the demos'."""
    return expert_rollouts(cube_env, 20, stepper)


@pytest.fixture(scope="module")
def expert_runs(expert_batch):
    return expert_batch[0]


@pytest.fixture(scope="module")
def cube_demos(expert_batch):
    return expert_batch[1]


def test_task_facts(cube_env):
    assert cube_env.action_size == 16 and cube_env.episode_length == 35
    assert cube_env.demo_placements.shape == (1, 2) and cube_env.eval_placements.shape == (10, 2)
    assert cube_env.task.base_policy == "openloop" and cube_env.task.seed_frames == 200
    assert cube_env.guide_mask.sum() == 6 and cube_env.semi_guide_mask.sum() == 12
    opt = cube_env.mj_model.opt  # one Cholesky factorisation at a time (the XML's comment)
    assert opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    gap = np.abs(cube_env.eval_placements[:, 1] - cube_env.demo_placements[0, 1]).min()
    assert gap >= 2 * cf.TOLERANCE - 1e-6  # twice the tolerance from the demo's, along the push


def test_finger_ik_reaches_the_points_it_is_asked_for():
    points = jnp.array([[0.03, 0.027], [0.0, 0.03], [-0.02, 0.035]])
    flex = jax.vmap(lambda p: hand.finger_ik(p, cf.FLEX3))(points)
    np.testing.assert_allclose(np.asarray(hand.finger_fk(flex)), np.asarray(points), atol=1e-5)


def test_validation_placements_are_far_from_the_validation_demo(cube_env):
    from experiments.diagnostics.sweep import validation_placements
    placements = validation_placements(cube_env)
    evals = cube_env.eval_placements
    assert np.linalg.norm(placements[:, None] - evals[None], axis=-1).min() >= 0.02
    def gap(demos):
        return np.abs(placements[:, None, 1] - np.asarray(demos)[None, :, 1]).min(1)
    assert gap(cube_env.demo_placements).max() < cf.TOLERANCE  # the replay's own band
    assert gap(cube_env.task.validation_demo_placements).min() >= 2 * cf.TOLERANCE


def test_expert_flips_every_eval_placement(cube_env, expert_runs, cube_demos):
    _, states, actions = expert_runs
    assert bool(states.success[:10, -1].all())
    assert float(states.success[10:, -1].mean()) >= 0.9
    assert float(jnp.abs(actions).max()) <= 1.0
    assert cube_demos.success.all()


def flex_offset(placement, demo_placement, t):
    """The oracle's offset from the demo's servo targets after step t: the expert's targets
    for this placement less the demo's (the guide mask keeps the two proximal flexions)."""
    return cf.joint_targets(placement, t) - cf.joint_targets(demo_placement, t)


def test_open_loop_misses_and_the_oracle_flex_offset_fixes_it(cube_env, cube_demos, stepper):
    sampled = cube_env.sample_placements(jax.random.PRNGKey(11), 30)
    both = jnp.concatenate([jnp.asarray(cube_env.eval_placements), sampled])
    open_loop, oracle = replay_successes(stepper, cube_demos, both, flex_offset)
    assert open_loop[:10].mean() <= 0.3
    assert 0.2 <= open_loop[10:].mean() < 0.9  # it flips the cubes near its demo's
    assert oracle[:10].all() and oracle[10:].mean() >= 0.95


def _place_cube(d, placement):
    d.qpos[cf._CUBE_QPOS:cf._CUBE_QPOS + 2] = placement


def test_mjx_matches_mujoco_c(cube_env, expert_runs):
    """The MJX expert's actions replayed in MuJoCo C: the joints follow the same path to
    0.02 rad until the push (the fingers' free motion), and C flips the cube too."""
    for k in (0, 6):
        placement, actions = np.asarray(expert_runs[0][k]), np.asarray(expert_runs[2][k])
        states = jax.tree.map(lambda x: x[k], expert_runs[1])
        _, qpos = c_replay(cube_env, placement, actions, _place_cube)
        free = cf.APPROACH_STEPS
        np.testing.assert_allclose(np.asarray(states.data.qpos[:free, :hand.N_JOINTS]),
                                   qpos[:free, :hand.N_JOINTS], atol=0.02)
        qw, qx, qy, qz = qpos[-1, cf._CUBE_QPOS + 3:cf._CUBE_QPOS + 7]
        up_y = 2 * (qy * qz - qw * qx)  # the body z axis's y component
        assert -up_y > cf.FLIPPED_COS


def test_camera_matches_mujoco_renderer(cube_env):
    """Random joint poses and cube poses (upright, tilted, tipped) over the region."""
    rng = np.random.default_rng(2)
    lo, hi = cube_env.mj_model.jnt_range[:hand.N_JOINTS, 0], cube_env.mj_model.jnt_range[:hand.N_JOINTS, 1]
    qs = []
    for _ in range(10):
        axis = rng.normal(size=3)
        angle = rng.uniform(0, np.pi)
        quat = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis / np.linalg.norm(axis)])
        centre = [*rng.uniform(cf.REGION_LOW, cf.REGION_HIGH), cf.REST_HEIGHT + 0.01]
        qs.append(np.concatenate([rng.uniform(lo, hi), centre, quat]))
    scores = renderer_agreement(cube_env.mj_model, qs, cube_env.camera)
    assert scores.min() >= 0.97, scores


def _blue_pixels(frame):
    """Pixels of the cube's far face (blue), which faces up once the cube is flipped."""
    f = np.asarray(frame, np.int32)
    return int(((f[..., 2] > 150) & (f[..., 2] - f[..., 0] > 80)).sum())


def test_the_flip_shows_in_pixels(cube_demos):
    """Before, the camera sees the cube's white top; after, its blue far face on top."""
    for pix in cube_demos.pixels:
        assert _blue_pixels(pix[0]) < 5
        assert _blue_pixels(pix[-1]) > 20


def test_a_push_that_stops_short_is_not_a_flip(cube_env, stepper):
    """The expert's push stopped 1.2 cm early: the cube tilts and falls back."""
    p = jnp.asarray(cube_env.eval_placements[1])
    short = p.at[1].add(0.012)  # plans the push for a cube nearer the fingers

    def policy(s):
        goal = jnp.where(s.t < cf.APPROACH_STEPS, cf.joint_targets(p, s.t.astype(jnp.float32)),
                         cf.joint_targets(short, s.t.astype(jnp.float32)))
        return jnp.clip((goal - s.data.ctrl) / cube_env.task.step_size, -1, 1)

    states = jax.tree.map(lambda x: x[0], stepper.rollout(policy, p[None])[0])
    up = np.asarray(states.data.xmat[-1, -1][:, 2])
    assert not bool(states.success[-1])
    assert up[2] > 0.9  # back on its bottom face


def test_random_bound_actions_stay_finite(stepper):
    assert_random_bound_actions_stay_finite(stepper)


def test_dense_reward_and_success_from_the_pose():
    task = cf.CubeFlip()
    tipped = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # body z along -y

    def data(centre, xmat):
        return SimpleNamespace(xpos=jnp.array([centre]), xmat=jnp.array([xmat]))

    resting = [0.0, -0.02, cf.HALF]
    assert float(task.dense_reward(None, data(resting, tipped), None)) == pytest.approx(0.0, abs=1e-6)
    assert float(task.dense_reward(None, data(resting, np.eye(3)), None)) == pytest.approx(-0.5, abs=1e-6)
    assert bool(task.success(None, data(resting, tipped), None))
    assert not bool(task.success(None, data(resting, np.eye(3)), None))
    assert not bool(task.success(None, data(resting, tipped.T), None))  # tipped the other way
    assert not bool(task.success(None, data([0.0, -0.02, 0.05], tipped), None))  # in the air
    off = [0.0, hand.PALM_CENTRE_Y - hand.PALM_HALF[1] - 0.01, cf.HALF]
    assert not bool(task.success(None, data(off, tipped), None))  # off the palm


def test_tip_actions_move_the_fingertips_in_their_plane(cube_env):
    """With `tip_actions`, a finger's flex-1 and flex-2 entries move its tip's target by
    `tip_step` per unit in (y, z); the abduction, distal flexion and thumb stay joint deltas;
    `joints_to_action` inverts it for a reachable goal."""
    task = cf.CubeFlip(tip_actions=True)
    m = cube_env.mjx_model
    ctrl = jnp.asarray(np.tile([0.05, 0.6, 0.5, cf.FLEX3], 4), jnp.float32)
    data = SimpleNamespace(ctrl=ctrl)
    action = jnp.asarray(np.tile([0.5, 0.3, -0.4, 0.2], 4), jnp.float32)
    new = task.action_to_ctrl(m, data, action).reshape(4, 4)
    old = ctrl.reshape(4, 4)
    moved = hand.finger_fk(new[:3, 1:]) - hand.finger_fk(old[:3, 1:])
    np.testing.assert_allclose(np.asarray(moved), np.tile([0.3, -0.4], (3, 1)) * task.tip_step, atol=2e-5)
    np.testing.assert_allclose(np.asarray(new[:, 0]), np.asarray(old[:, 0]) + 0.5 * task.step_size, atol=1e-6)
    np.testing.assert_allclose(np.asarray(new[3]), np.asarray(old[3]) + np.array([0.5, 0.3, -0.4, 0.2]) * task.step_size, atol=1e-6)
    back = task.joints_to_action(m, data, new.reshape(-1))
    np.testing.assert_allclose(np.asarray(back), np.asarray(action), atol=1e-3)
