"""Drawer and door opening's calibration, one set of tests for the two hook-and-pull tasks:
the expert, the replayed demo's misses and the oracle offset within the guided axes,
physics against MuJoCo C, the egocentric camera against MuJoCo's renderer, near misses
(the gripper left open, the hooks above the bar), bounded random actions, the success
test and the dense reward."""
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.tasks import door_open, drawer_open, stretch
from tests.calibration import (Stepper, assert_random_bound_actions_stay_finite, c_replay, expert_rollouts,
                               renderer_agreement, start_pose_replays)

# per task: its module, its joint that opens (metres or radians), the success threshold,
# what the expert's opening reaches at least, and the task class
TASKS = {"drawer_open": (drawer_open, "drawer", drawer_open.SUCCESS_OPENING, 0.11, drawer_open.DrawerOpen),
         "door_open": (door_open, "door", door_open.SUCCESS_ANGLE, 0.55, door_open.DoorOpen)}
OPENS = 5  # the qpos index of what opens, after the robot's three slides and two fingers


@pytest.fixture(scope="module", params=list(TASKS))
def env(request):
    return envs.make(request.param)


@pytest.fixture(scope="module")
def stepper(env):
    return Stepper(env)


@pytest.fixture(scope="module")
def expert_batch(env, stepper):
    """The expert on the eval start poses, 30 sampled ones and the demo's."""
    return expert_rollouts(env, 30, stepper)


@pytest.fixture(scope="module")
def expert_runs(expert_batch):
    return expert_batch[0]


def test_task_facts(env):
    module, joint, *_ = TASKS[env.task.name]
    assert env.action_size == 4 and env.episode_length == {"drawer_open": 23, "door_open": 25}[env.task.name]
    assert env.task.base_policy == "openloop" and env.camera == "gripper_cam"
    assert env.demo_placements.shape == (1, 2) and env.eval_placements.shape == (10, 2)
    np.testing.assert_array_equal(env.guide_mask, [1, 0, 1, 0])
    offsets = np.linalg.norm((env.eval_placements - env.demo_placements) / module.TOLERANCE, axis=-1)
    assert offsets.min() >= 2.0  # twice the tolerance from the demo's start pose
    assert env.mj_model.npair == 6  # fingers and hooks x bar, hooks x the front the bar stands on
    assert env.mj_model.joint(joint).qposadr[0] == OPENS
    assert env.mj_model.body(int(env.mj_model.cam_bodyid[env.camera_id])).name == "gripper"


def test_start_pose_moves_the_robot_not_the_world(env):
    s = env.reset(jax.random.PRNGKey(0), jnp.array([-0.03, 0.04]))
    np.testing.assert_allclose(np.asarray(stretch.tip_position(s.data)),
                               stretch.HOME_TIP + np.array([-0.03, 0.0, 0.04]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(s.data.ctrl), [-0.03, 0.0, 0.04, 0.0], atol=1e-7)
    assert float(s.data.qpos[OPENS]) == 0.0 and not bool(s.success)


def test_expert_succeeds_everywhere(env, expert_batch):
    (_, states, actions), demos = expert_batch
    assert bool(states.success[:, -1].all())
    assert float(jnp.abs(actions).max()) <= 1.0
    # the bar rides in the hooks all the way: what opens follows the pull
    assert float(states.data.qpos[:, -1, OPENS].min()) > TASKS[env.task.name][3]
    assert demos.success.all()


def test_open_loop_misses_and_the_oracle_offset_fixes_it(stepper, expert_batch):
    open_loop, oracle = start_pose_replays(stepper, expert_batch[1])
    # the replay's hooks catch the bar within its tolerance of the demo's start pose, about
    # a third of the region (the paper's drawer and door: 0.2)
    assert open_loop[:10].mean() <= 0.3 and open_loop[10:].mean() <= 0.5
    assert oracle[:10].all() and oracle[10:].mean() >= 0.95


def test_mjx_matches_mujoco_c(env, expert_runs):
    """The MJX expert's actions replayed in MuJoCo C: the tip's path and every joint, what
    opens among them, agree to 1e-4 (m, rad; measured 1e-7, float32's round-off), and it
    opens there too."""
    placements, states, actions = jax.tree.map(lambda x: x[:3], expert_runs)
    for k in range(3):
        tips, qpos = c_replay(env, placements[k], actions[k], env.task.set_placement_c)
        np.testing.assert_allclose(np.asarray(states.data.site_xpos[k, :, 0]), tips, atol=1e-4)
        np.testing.assert_allclose(np.asarray(states.data.qpos[k]), qpos, atol=1e-4)
        assert qpos[-1, OPENS] > TASKS[env.task.name][2]


def test_near_misses_leave_it_shut(env, stepper):
    """The expert's path with the gripper never closed, or with the hooks 3 cm above the
    bar's middle (closed over its end), opens it by under a quarter of the success
    threshold; the expert itself opens it."""
    def policy(s, lift_close):
        lift, close = lift_close
        # the expert told its targets are `lift` lower than they are steers that much higher
        a = env.expert_action(s.replace(data=s.data.replace(ctrl=s.data.ctrl.at[2].add(-lift))))
        return a.at[3].set(jnp.where(close, a[3], 1.0))

    (success, qpos), _ = stepper.rollout(policy, jnp.zeros((3, 2)), keep=lambda s: (s.success, s.data.qpos),
                                         per_episode=(jnp.array([0.0, 0.03, 0.0]), jnp.array([False, True, True])))
    success, opened = success[:, -1], qpos[:, -1, OPENS]
    assert not bool(success[0]) and not bool(success[1]) and bool(success[2])
    assert float(opened[:2].max()) < TASKS[env.task.name][2] / 4, opened


def test_random_bound_actions_stay_finite(stepper):
    assert_random_bound_actions_stay_finite(stepper, n_joints=3, slack=0.01)


def _camera_inside_a_box(m, q):
    """Whether the camera lies inside a box geom at joint positions `q` (a wide-open door or
    drawer swept through the robot: no contact pair stops that, and the two renderers differ
    on a solid's inside)."""
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    boxes = np.nonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_BOX)[0]
    local = np.einsum("gji,gj->gi", d.geom_xmat[boxes].reshape(-1, 3, 3), d.cam_xpos[0] - d.geom_xpos[boxes])
    return bool((np.abs(local) <= m.geom_size[boxes]).all(-1).any())


def test_egocentric_camera_matches_mujoco_renderer(env, expert_runs):
    """Segmentation against MuJoCo's renderer on expert and random configurations (open or
    shut, the fingers anywhere in their travel; the camera outside every solid)."""
    _, states, _ = expert_runs
    qs = list(np.asarray(states.data.qpos[:4, ::3]).reshape(-1, env.mj_model.nq))
    rng = np.random.default_rng(2)
    lo, hi = env.mj_model.jnt_range[:, 0], env.mj_model.jnt_range[:, 1].copy()
    hi[stretch.QPOS_INDEX[1]] = 0.1  # the arm's extension short of the front
    random = [q for q in rng.uniform(lo, hi, (16, len(lo))) if not _camera_inside_a_box(env.mj_model, q)]
    assert len(random) >= 8
    scores = renderer_agreement(env.mj_model, qs + random[:8], env.camera)
    assert scores.min() >= 0.97, scores


@pytest.mark.parametrize("name", list(TASKS))
def test_success_and_dense_reward(name):
    module, _, threshold, _, cls = TASKS[name]
    task = cls()

    def data(tip, opened):
        return SimpleNamespace(site_xpos=jnp.array([tip]), qpos=jnp.zeros(6).at[OPENS].set(opened))

    grasp = np.asarray(module.grasp_point())
    assert not bool(task.success(None, data(grasp, 0.0), None))
    assert not bool(task.success(None, data(grasp, threshold * 0.95), None))
    assert bool(task.success(None, data(grasp, threshold * 1.05), None))
    r = lambda tip, opened: float(task.dense_reward(None, data(tip, opened), None))
    assert r(grasp, 0.0) == pytest.approx(0.0, abs=1e-6)
    assert r(grasp + np.array([0, -0.05, 0]), 0.0) == pytest.approx(-0.05, abs=1e-6)
    assert r(grasp + np.array([0, -0.1, 0]), threshold) == pytest.approx(0.1, abs=1e-6)
    assert r(grasp, threshold / 2) > r(grasp, 0.0)
