"""Light switch's calibration: the expert, the replayed demo's misses and the oracle offset
within the guided axes, physics against MuJoCo C, the egocentric camera against MuJoCo's
renderer, a press on the wrong half, bounded random actions, the success test and the
dense reward."""
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.tasks import light_switch as ls
from envs.tasks import stretch
from tests.calibration import (Stepper, assert_random_bound_actions_stay_finite, c_replay, expert_rollouts,
                               renderer_agreement, start_pose_replays)


@pytest.fixture(scope="module")
def switch_env():
    return envs.make("light_switch")


@pytest.fixture(scope="module")
def stepper(switch_env):
    return Stepper(switch_env)


@pytest.fixture(scope="module")
def expert_batch(switch_env, stepper):
    """The expert on the eval start poses, 30 sampled ones and the demo's."""
    return expert_rollouts(switch_env, 30, stepper)


@pytest.fixture(scope="module")
def expert_runs(expert_batch):
    return expert_batch[0]


def test_task_facts(switch_env):
    env = switch_env
    assert env.action_size == 3 and env.episode_length == 18
    assert env.task.base_policy == "openloop" and env.camera == "gripper_cam"
    assert env.demo_placements.shape == (1, 2) and env.eval_placements.shape == (10, 2)
    np.testing.assert_array_equal(env.guide_mask, [1, 0, 1])
    offsets = np.linalg.norm((env.eval_placements - env.demo_placements) / ls.TOLERANCE, axis=-1)
    assert offsets.min() >= 2.0  # twice the tolerance from the demo's start pose
    assert env.mj_model.npair == 8  # two hooks x (two rocker halves, plate, wall)
    # the egocentric camera rides in the gripper
    assert env.mj_model.body(int(env.mj_model.cam_bodyid[env.camera_id])).name == "gripper"


def test_start_pose_moves_the_robot_not_the_world(switch_env):
    p = jnp.array([0.03, -0.02])
    s = switch_env.reset(jax.random.PRNGKey(0), p)
    np.testing.assert_allclose(np.asarray(stretch.tip_position(s.data)),
                               stretch.HOME_TIP + np.array([0.03, 0.0, -0.02]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(s.data.ctrl), [0.03, 0.0, -0.02], atol=1e-7)
    rocker = switch_env.mj_model.body("rocker").id
    np.testing.assert_allclose(np.asarray(s.data.xpos[rocker]), ls.SWITCH, atol=1e-6)
    assert float(ls.rocker_angle(s.data)) == pytest.approx(ls.ON_ANGLE) and not bool(s.success)


def test_expert_succeeds_everywhere(expert_batch):
    (_, states, actions), demos = expert_batch
    assert bool(states.success[:, -1].all())
    assert float(jnp.abs(actions).max()) <= 1.0
    assert demos.success.all()


def test_open_loop_misses_and_the_oracle_offset_fixes_it(stepper, expert_batch):
    open_loop, oracle = start_pose_replays(stepper, expert_batch[1])
    # over the whole region the replay presses the upper half where the lift is within its
    # tolerance of the demo's, about a third of it (the paper's switch: 0.2)
    assert open_loop[:10].mean() <= 0.3 and open_loop[10:].mean() <= 0.5
    assert oracle[:10].all() and oracle[10:].mean() >= 0.95


def test_mjx_matches_mujoco_c(switch_env, expert_runs):
    """The MJX expert's actions replayed in MuJoCo C: the tip's path and every joint, the
    rocker's among them, agree to 1e-4 (m, rad; measured 4e-7, float32's round-off), and
    the switch goes off there too."""
    placements, states, actions = jax.tree.map(lambda x: x[:3], expert_runs)
    for k in range(3):
        tips, qpos = c_replay(switch_env, placements[k], actions[k], switch_env.task.set_placement_c)
        np.testing.assert_allclose(np.asarray(states.data.site_xpos[k, :, 0]), tips, atol=1e-4)
        np.testing.assert_allclose(np.asarray(states.data.qpos[k]), qpos, atol=1e-4)
        assert ls.ON_ANGLE + qpos[-1, ls.ROCKER_QPOS] < ls.SUCCESS_ANGLE


def test_a_press_on_the_lower_half_leaves_it_on(switch_env, stepper):
    """Pressed 2 cm below the hinge (the lower half, already in), or 2.5 cm above the
    rocker's top on the plate, the rocker stays on."""
    def press_at(s, dz):
        goal = jnp.array([ls.SWITCH[0], ls.PRESS_Y, ls.SWITCH[2] + dz])
        tip = stretch.tip_position(s.data)
        near = jnp.where(s.t < 8, ls.APPROACH_Y, goal[1])
        return jnp.clip((jnp.array([goal[0], near, goal[2]]) - tip) / switch_env.task.step_size, -1, 1)

    (success, tips), _ = stepper.rollout(press_at, jnp.zeros((3, 2)), per_episode=jnp.array([-0.02, 0.05, ls.PRESS_HEIGHT]),
                                         keep=lambda s: (s.success, jax.vmap(stretch.tip_position)(s.data)))
    success, tip_y = success[:, -1], tips[:, -1, 1]
    assert not bool(success[0]) and not bool(success[1]) and bool(success[2])
    assert float(tip_y[1]) < ls.PLATE_FRONT  # it was pressed against the plate, not through it


def test_random_bound_actions_stay_finite(stepper):
    assert_random_bound_actions_stay_finite(stepper, n_joints=3, slack=0.01)


def test_egocentric_camera_matches_mujoco_renderer(switch_env, expert_runs):
    """Segmentation against MuJoCo's renderer on expert and random configurations: the
    camera moves with the gripper."""
    _, states, _ = expert_runs
    qs = list(np.asarray(states.data.qpos[:4, ::3]).reshape(-1, switch_env.mj_model.nq))
    rng = np.random.default_rng(2)
    lo, hi = switch_env.mj_model.jnt_range[:, 0], switch_env.mj_model.jnt_range[:, 1].copy()
    hi[stretch.QPOS_INDEX[1]] = 0.1  # the arm's extension short of the wall (the hooks stop there)
    qs += [rng.uniform(lo, hi) for _ in range(8)]
    scores = renderer_agreement(switch_env.mj_model, qs, switch_env.camera)
    assert scores.min() >= 0.97, scores


def test_the_view_moves_with_the_robot(switch_env):
    """Started 8 cm further right, the robot sees the plate further left in its first frame."""
    from envs import render as R
    plate = switch_env.mj_model.geom("plate").id

    def plate_columns(p):
        data = switch_env.reset(jax.random.PRNGKey(0), jnp.array(p)).data
        seg = np.asarray(R.segmentation(switch_env.mjx_model, data, switch_env.camera, 84, 84))
        return np.nonzero((seg == plate).any(0))[0].mean()
    assert plate_columns([-0.04, 0.0]) - plate_columns([0.04, 0.0]) > 8


def test_success_and_dense_reward():
    task = ls.LightSwitch()

    def data(tip, angle):
        return SimpleNamespace(site_xpos=jnp.array([tip]), qpos=jnp.array([0.0, 0.0, 0.0, angle - ls.ON_ANGLE]))

    press = np.asarray(ls.press_point())
    assert not bool(task.success(None, data(press, ls.ON_ANGLE), None))
    assert bool(task.success(None, data(press, ls.OFF_ANGLE), None))
    assert not bool(task.success(None, data(press, 0.0), None))  # the middle is not off
    r = lambda tip, angle: float(task.dense_reward(None, data(tip, angle), None))
    assert r(press, ls.ON_ANGLE) == pytest.approx(0.0, abs=1e-6)
    assert r(press + np.array([0, -0.05, 0]), ls.ON_ANGLE) == pytest.approx(-0.05, abs=1e-6)
    assert r(press + np.array([0, -0.05, 0]), ls.OFF_ANGLE) == pytest.approx(0.1, abs=1e-6)
    assert r(press, 0.0) > r(press, ls.ON_ANGLE)


def test_start_poses_outside_the_range_are_refused(tmp_path, capsys):
    """`--eval-placements` with a start pose beyond the lift's range: a one-line error that
    names the range, and nothing written."""
    from experiments.run import main
    far = tmp_path / "far.npy"
    np.save(far, np.array([[0.0, 0.0], [0.0, 0.05]]))
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as e:
        main(["--task", "light_switch", "--out", str(out), "--eval-placements", str(far)])
    err = capsys.readouterr().err.strip()
    assert e.value.code != 0 and len(err.splitlines()) == 1, err
    assert "1 of 2 lie outside the region [[-0.04, -0.035], [0.04, 0.035]]" in err, err
    assert not out.exists()
