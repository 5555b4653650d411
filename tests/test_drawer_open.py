"""Drawer opening's calibration: the expert, the replayed demo's misses and the oracle
offset within the guided axes, physics against MuJoCo C, the egocentric camera against
MuJoCo's renderer, near misses (the gripper left open, the hooks above the bar), bounded
random actions, the success test and the dense reward."""
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.demos import collect_demos
from envs.tasks import drawer_open as dr
from envs.tasks import stretch
from tests.calibration import (assert_random_bound_actions_stay_finite, c_replay, expert_rollouts,
                               renderer_agreement, replay_policy)


@pytest.fixture(scope="module")
def drawer_env():
    return envs.make("drawer_open")


@pytest.fixture(scope="module")
def expert_runs(drawer_env):
    """The expert on the eval start poses then 30 sampled ones."""
    return expert_rollouts(drawer_env, 30)


def test_task_facts(drawer_env):
    env = drawer_env
    assert env.action_size == 4 and env.episode_length == 23
    assert env.task.base_policy == "openloop" and env.camera == "gripper_cam"
    assert env.demo_placements.shape == (1, 2) and env.eval_placements.shape == (10, 2)
    np.testing.assert_array_equal(env.guide_mask, [1, 0, 1, 0])
    offsets = np.linalg.norm((env.eval_placements - env.demo_placements) / dr.TOLERANCE, axis=-1)
    assert offsets.min() >= 2.0  # twice the tolerance from the demo's start pose
    assert env.mj_model.npair == 6  # fingers and hooks x bar, hooks x the drawer's front
    assert env.mj_model.joint(dr.DRAWER_QPOS).name == "drawer"
    assert env.mj_model.body(int(env.mj_model.cam_bodyid[env.camera_id])).name == "gripper"


def test_start_pose_moves_the_robot_not_the_world(drawer_env):
    s = drawer_env.reset(jax.random.PRNGKey(0), jnp.array([-0.03, 0.04]))
    np.testing.assert_allclose(np.asarray(stretch.tip_position(s.data)),
                               stretch.HOME_TIP + np.array([-0.03, 0.0, 0.04]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(s.data.ctrl), [-0.03, 0.0, 0.04, 0.0], atol=1e-7)
    assert float(dr.opening(s.data)) == 0.0 and not bool(s.success)


def test_expert_succeeds_everywhere(drawer_env, expert_runs):
    _, states, actions = expert_runs
    assert bool(states.success[:, -1].all())
    assert float(jnp.abs(actions).max()) <= 1.0
    # the bar rides in the hooks all the way: the drawer follows the pull
    assert float(states.data.qpos[:, -1, dr.DRAWER_QPOS].min()) > dr.SUCCESS_OPENING + 0.03
    assert collect_demos(drawer_env).success.all()


def test_open_loop_misses_and_the_oracle_offset_fixes_it(drawer_env):
    env = drawer_env
    demos = collect_demos(env)
    axes = np.asarray(env.task.placement_axes)
    wanted = lambda p, q, t: jnp.zeros(env.action_size).at[axes].set(q)
    replay = replay_policy(env, demos, wanted)
    sampled = env.sample_placements(jax.random.PRNGKey(11), 40)
    both = jnp.concatenate([jnp.asarray(env.eval_placements), sampled])
    open_loop, oracle = np.asarray(replay(both, 0.0)), np.asarray(replay(both, 1.0))
    # the replay's hooks catch the bar within its tolerance of the demo's start pose, a
    # third of the region (the paper's drawer: 0.2)
    assert open_loop[:10].mean() <= 0.3 and open_loop[10:].mean() <= 0.5
    assert oracle[:10].all() and oracle[10:].mean() >= 0.95


def test_mjx_matches_mujoco_c(drawer_env, expert_runs):
    """The MJX expert's actions replayed in MuJoCo C: the tip's path agrees to 1 mm, the
    joints (the drawer's opening among them) to 2 cm, and the drawer opens there too."""
    placements, states, actions = jax.tree.map(lambda x: x[:3], expert_runs)
    for k in range(3):
        tips, qpos = c_replay(drawer_env, placements[k], actions[k], drawer_env.task.set_placement_c)
        np.testing.assert_allclose(np.asarray(states.data.site_xpos[k, :, 0]), tips, atol=1e-3)
        np.testing.assert_allclose(np.asarray(states.data.qpos[k]), qpos, atol=2e-2)
        assert qpos[-1, dr.DRAWER_QPOS] > dr.SUCCESS_OPENING


def test_near_misses_leave_it_shut(drawer_env):
    """The expert's path with the gripper never closed, or with the hooks 3 cm above the
    bar's middle (closed over its end), pulls nothing; the expert itself opens it."""
    env = drawer_env

    def run(lift, close):
        def policy(s):
            # the expert told its targets are `lift` lower than they are steers that much higher
            a = env.expert_action(s.replace(data=s.data.replace(ctrl=s.data.ctrl.at[2].add(-lift))))
            return a.at[3].set(jnp.where(close, a[3], 1.0))

        states, _ = env.rollout(policy, jnp.zeros(2))
        return states.success[-1], dr.opening(states.data)[-1]

    success, opened = jax.jit(jax.vmap(run))(jnp.array([0.0, 0.03, 0.0]), jnp.array([False, True, True]))
    assert not bool(success[0]) and not bool(success[1]) and bool(success[2])
    assert float(opened[:2].max()) < 0.02, opened


def test_random_bound_actions_stay_finite():
    assert_random_bound_actions_stay_finite("drawer_open", n_joints=3, slack=0.01)


def test_egocentric_camera_matches_mujoco_renderer(drawer_env, expert_runs):
    """Segmentation against MuJoCo's renderer on expert and random configurations (the
    drawer open or shut, the fingers anywhere in their travel)."""
    _, states, _ = expert_runs
    qs = list(np.asarray(states.data.qpos[:4, ::3]).reshape(-1, drawer_env.mj_model.nq))
    rng = np.random.default_rng(2)
    lo, hi = drawer_env.mj_model.jnt_range[:, 0], drawer_env.mj_model.jnt_range[:, 1].copy()
    hi[stretch.QPOS_INDEX[1]] = 0.1  # the arm's extension short of the drawer's front
    qs += [rng.uniform(lo, hi) for _ in range(8)]
    scores = renderer_agreement(drawer_env.mj_model, qs, drawer_env.camera)
    assert scores.min() >= 0.97, scores


def test_success_and_dense_reward():
    task = dr.DrawerOpen()

    def data(tip, opened):
        return SimpleNamespace(site_xpos=jnp.array([tip]), qpos=jnp.array([0.0, 0.0, 0.0, 0.0, 0.0, opened]))

    grasp = np.asarray(dr.grasp_point())
    assert not bool(task.success(None, data(grasp, 0.0), None))
    assert not bool(task.success(None, data(grasp, dr.SUCCESS_OPENING - 0.005), None))
    assert bool(task.success(None, data(grasp, dr.SUCCESS_OPENING + 0.005), None))
    r = lambda tip, opened: float(task.dense_reward(None, data(tip, opened), None))
    assert r(grasp, 0.0) == pytest.approx(0.0, abs=1e-6)
    assert r(grasp + np.array([0, -0.05, 0]), 0.0) == pytest.approx(-0.05, abs=1e-6)
    assert r(grasp + np.array([0, -0.1, 0]), dr.SUCCESS_OPENING) == pytest.approx(0.1, abs=1e-6)
    assert r(grasp, 0.04) > r(grasp, 0.0)
