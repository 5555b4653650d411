"""Bill pick's calibration: the expert, the replayed demo's misses and the oracle offset
within the guided joint, physics against MuJoCo C, the camera against MuJoCo's renderer,
a pinch without the fingers on top, bounded random actions, the success test and the dense
reward."""
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.tasks import bill_pick as bp
from envs.tasks import hand
from tests.calibration import (Stepper, assert_random_bound_actions_stay_finite, c_replay, expert_rollouts,
                               renderer_agreement, replay_successes)


@pytest.fixture(scope="module")
def bill_env():
    return envs.make("bill_pick")


@pytest.fixture(scope="module")
def stepper(bill_env):
    return Stepper(bill_env)


@pytest.fixture(scope="module")
def expert_batch(bill_env, stepper):
    """The expert on the eval placements, 20 sampled ones and the demos'."""
    return expert_rollouts(bill_env, 20, stepper)


@pytest.fixture(scope="module")
def expert_runs(expert_batch):
    return expert_batch[0]


@pytest.fixture(scope="module")
def bill_demos(expert_batch):
    return expert_batch[1]


def test_task_facts(bill_env):
    assert bill_env.action_size == 16 and bill_env.episode_length == 36
    assert bill_env.demo_placements.shape == (1, 2) and bill_env.eval_placements.shape == (10, 2)
    assert bill_env.task.base_policy == "openloop" and bill_env.task.seed_frames == 200
    assert bill_env.guide_mask.sum() == 1 and bill_env.guide_mask[hand.joint_names().index("thumb_abd")] == 1
    assert bill_env.semi_guide_mask.sum() == 8
    opt = bill_env.mj_model.opt  # one Cholesky factorisation at a time (cube flip's XML comment)
    assert opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    assert bill_env.mj_model.npair == 7  # bill-stand, bill-4 links, stand-2 thumb links
    gap = np.linalg.norm(bill_env.eval_placements - bill_env.demo_placements[0], axis=1).min()
    assert gap >= 2 * bp.TOLERANCE - 1e-6


def test_validation_placements_are_far_from_the_validation_demo(bill_env):
    from experiments.diagnostics.sweep import validation_placements
    placements = validation_placements(bill_env)
    evals = bill_env.eval_placements
    assert np.linalg.norm(placements[:, None] - evals[None], axis=-1).min() >= bill_env.task.validation_distance

    def gap(demos):  # along y, along the slide
        return np.abs(placements[:, None, 1] - np.asarray(demos)[None, :, 1]).min(1)
    assert gap(bill_env.demo_placements).max() <= bp.TOLERANCE + 1e-3  # the replay's own band
    assert gap(bill_env.task.validation_demo_placements).min() >= bp.TOLERANCE


def test_expert_lifts_every_eval_bill(bill_env, expert_runs, bill_demos):
    _, states, actions = expert_runs
    assert bool(states.success[:10, -1].all())
    assert float(states.success[10:, -1].mean()) >= 0.9
    assert float(jnp.abs(actions).max()) <= 1.0
    assert bill_demos.success.all()


def yaw_offset(placement, demo_placement, t):
    """The oracle's offset from the demo's servo targets after step t: the expert's targets
    for this placement less the demo's (they differ in the thumb's yaw alone)."""
    return bp.joint_targets(placement, t) - bp.joint_targets(demo_placement, t)


def test_open_loop_misses_and_the_oracle_yaw_offset_fixes_it(bill_env, stepper, bill_demos):
    sampled = bill_env.sample_placements(jax.random.PRNGKey(11), 30)
    both = jnp.concatenate([jnp.asarray(bill_env.eval_placements), sampled])
    open_loop, oracle = replay_successes(stepper, bill_demos, both, yaw_offset)
    assert open_loop[:10].mean() <= 0.3
    assert 0.2 <= open_loop[10:].mean() < 0.9  # it lifts the bills near its demo's
    assert oracle[:10].all() and oracle[10:].mean() >= 0.9


def _place(d, placement):
    d.qpos[bp._STAND_QPOS:bp._STAND_QPOS + 2] = np.asarray(bp.stand_edge(placement))
    d.qpos[bp._BILL_QPOS:bp._BILL_QPOS + 2] = placement


def _c_clearance(qpos):
    """The bill's lowest corner above the stand's top, from MuJoCo C's qpos."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, qpos[bp._BILL_QPOS + 3:bp._BILL_QPOS + 7])
    return qpos[bp._BILL_QPOS + 2] - np.abs(rot.reshape(3, 3)[2]) @ bp.BILL_HALF - bp.STAND_TOP


def test_mjx_matches_mujoco_c(bill_env, expert_runs):
    """The MJX expert's actions replayed in MuJoCo C: the joints follow the same path to
    JOINT_ATOL over the whole episode, the bill ends within 2 mm of MJX's, and C lifts it
    clear too."""
    for k in (0, 9):
        placement, actions = np.asarray(expert_runs[0][k]), np.asarray(expert_runs[2][k])
        states = jax.tree.map(lambda x: x[k], expert_runs[1])
        _, qpos = c_replay(bill_env, placement, actions, _place)
        np.testing.assert_allclose(np.asarray(states.data.qpos[:, :hand.N_JOINTS]),
                                   qpos[:, :hand.N_JOINTS], atol=JOINT_ATOL)
        np.testing.assert_allclose(np.asarray(states.data.qpos[-1, bp._BILL_QPOS:bp._BILL_QPOS + 3]),
                                   qpos[-1, bp._BILL_QPOS:bp._BILL_QPOS + 3], atol=0.002)
        assert _c_clearance(qpos[-1]) >= bp.LIFTED


JOINT_ATOL = 0.02


def test_camera_matches_mujoco_renderer(bill_env):
    """Random joint poses, the stand over the region and the bill on it or tilted above it."""
    rng = np.random.default_rng(2)
    m = bill_env.mj_model
    lo, hi = m.jnt_range[:hand.N_JOINTS, 0], m.jnt_range[:hand.N_JOINTS, 1]
    qs = []
    for _ in range(10):
        p = rng.uniform(bp.REGION_LOW, bp.REGION_HIGH)
        centre = [p[0], p[1] - rng.uniform(0, 0.03), bp.STAND_TOP + bp.BILL_HALF[2] + rng.uniform(0, 0.01)]
        angle = rng.uniform(-0.3, 0.3)
        quat = [np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0]  # pitched about x
        qs.append(np.concatenate([rng.uniform(lo, hi), np.asarray(bp.stand_edge(p)), centre, quat]))
    scores = renderer_agreement(m, qs, bill_env.camera)
    assert scores.min() >= 0.97, scores


def test_a_pinch_without_the_fingers_on_top_is_not_a_pick(bill_env, stepper):
    """The expert with the fingers held 2 cm above the overhang: the thumb lifts the bill's
    near edge (higher than the expert does) but its far end stays on the stand and no
    finger holds it (MuJoCo C: the near edge 1.9 cm up, the lowest corner on the stand)."""
    p = jnp.asarray(bill_env.demo_placements[0])
    start = sum(s for s, _, _ in bp.FINGER_PLAN[:5])

    def goal(t):
        lift = jnp.clip((t + 1.0 - bp.LIFT_START) / bp.LIFT_STEPS, 0.0, 1.0) * bp.LIFT
        flex = bp.pad_ik(jnp.stack([bp.PAD_TIP, bp.PAD_Z + 0.02 + lift]))
        away = jnp.concatenate([jnp.zeros(1), flex])
        full = bp.joint_targets(p, t)
        return jnp.where(t >= start, full.at[:4].set(away).at[4:8].set(away), full)

    def policy(s):
        return jnp.clip((goal(s.t.astype(jnp.float32)) - s.data.ctrl) / bill_env.task.step_size, -1, 1)

    states, _ = stepper.rollout(policy, p[None])
    states = jax.tree.map(lambda x: x[0], states)
    last = jax.tree.map(lambda x: x[-1], states.data)
    centre, rot = np.asarray(last.xpos[-1]), np.asarray(last.xmat[-1])
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * bp.BILL_HALF
    heights = centre[2] + corners @ rot[2] - bp.STAND_TOP
    assert not bool(states.success[-1])
    assert heights.max() > 0.01 and heights.min() < bp.LIFTED  # up at one edge, not clear


def test_random_bound_actions_stay_finite(stepper):
    assert_random_bound_actions_stay_finite(stepper)


def test_dense_reward_and_success_from_the_pose():
    task = bp.BillPick()
    rest = bp.STAND_TOP + bp.BILL_HALF[2]

    def data(z, rot=np.eye(3), thumb=(0.0, -0.03, -0.005), finger=(0.0, -0.03, 0.01)):
        centre = np.array([0.008, 0.02, z])
        tips = [centre + np.asarray(finger), centre + np.asarray(finger), centre + [0.0, 0.05, 0.0],
                centre + np.asarray(thumb)]
        return SimpleNamespace(xpos=jnp.array([centre]), xmat=jnp.array([rot]), site_xpos=jnp.array(tips))

    lifted = rest + bp.LIFT
    assert float(task.dense_reward(None, data(lifted), None)) == pytest.approx(0.0, abs=1e-6)
    assert float(task.dense_reward(None, data(rest), None)) == pytest.approx(-1.0, abs=1e-6)
    assert bool(task.success(None, data(lifted), None))
    assert not bool(task.success(None, data(rest), None))  # pinched, still on the stand
    assert not bool(task.success(None, data(rest + bp.LIFTED * 0.5), None))  # a near miss: 1.5 mm up
    a = 0.2  # pitched, its near edge up and its far end on the stand
    tilted = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    assert not bool(task.success(None, data(rest + bp.BILL_HALF[1] * np.sin(a), tilted), None))
    assert -1.0 < float(task.dense_reward(None, data(rest + bp.BILL_HALF[1] * np.sin(a), tilted), None)) < -0.25
    assert not bool(task.success(None, data(lifted, thumb=(0.0, -0.03, 0.005)), None))  # thumb over it
    assert not bool(task.success(None, data(lifted, finger=(0.0, -0.03, -0.01)), None))  # no finger on top
    assert not bool(task.success(None, data(lifted, thumb=(0.0, -0.07, -0.005)), None))  # thumb away
    assert not bool(task.success(None, data(-0.05), None))  # dropped
