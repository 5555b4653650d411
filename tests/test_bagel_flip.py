"""Bagel flip's calibration: the expert, the replayed demos' misses and the oracle offset
along z alone, the servos against MuJoCo C, the camera against MuJoCo's renderer, the flip
in pixels, the success test, the dense reward and a foreign demos file."""
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.demos import Demos, load_demos, save_demos
from envs.tasks import bagel_flip as bf
from tests.calibration import Stepper, c_replay, expert_rollouts, renderer_agreement, replay_successes


@pytest.fixture(scope="module")
def bagel_env():
    return envs.make("bagel_flip")


@pytest.fixture(scope="module")
def stepper(bagel_env):
    return Stepper(bagel_env)


@pytest.fixture(scope="module")
def expert_batch(bagel_env, stepper):
    """The expert on the eval placements, 20 sampled ones and the demos'."""
    return expert_rollouts(bagel_env, 20, stepper)


@pytest.fixture(scope="module")
def expert_runs(expert_batch):
    return expert_batch[0]


@pytest.fixture(scope="module")
def bagel_demos(expert_batch):
    return expert_batch[1]


def test_task_facts(bagel_env):
    assert bagel_env.action_size == 4 and bagel_env.episode_length == 25
    assert bagel_env.demo_placements.shape == (2, 2) and bagel_env.eval_placements.shape == (10, 2)
    np.testing.assert_allclose(bagel_env.guide_mask, [0, 0, 1, 0])
    np.testing.assert_allclose(bagel_env.semi_guide_mask, [1, 1, 1, 0])
    gap = np.abs(bagel_env.eval_placements[:, None, 0] - bagel_env.demo_placements[None, :, 0]).min()
    assert gap >= 2 * bf.TOLERANCE - 1e-6  # twice the tolerance from both demos', along the sweep


def test_validation_placements_are_far_from_the_validation_demos(bagel_env):
    """The task's own demos leave no validation placement beyond 1.5 cm of a demo's; the
    validation demos leave none within it."""
    from experiments.diagnostics.sweep import validation_placements
    placements = validation_placements(bagel_env)
    def gap(demos):
        return np.abs(placements[:, None, 0] - np.asarray(demos)[None, :, 0]).min(1)
    assert gap(bagel_env.demo_placements).max() < bf.TOLERANCE
    assert gap(bagel_env.task.validation_demo_placements).min() >= bf.TOLERANCE
    evals = bagel_env.eval_placements
    assert np.linalg.norm(placements[:, None] - evals[None], axis=-1).min() >= bagel_env.task.validation_distance


def test_expert_flips_every_eval_placement(bagel_env, expert_runs, bagel_demos):
    _, states, actions = expert_runs
    assert bool(states.success[:10, -1].all())
    assert float(states.success[10:, -1].mean()) >= 0.9
    assert float(jnp.abs(actions).max()) <= 1.0
    assert bagel_demos.success.all()


def ramp_offset(placement, demo_placement, t):
    """The oracle's offset from the demo's servo targets after step t: the blade's height
    moved onto the expert's ramp for this placement (the sweep along x is every placement's)."""
    dz = bf.tool_targets(placement, t)[2] - bf.tool_targets(demo_placement, t)[2]
    return jnp.zeros(4).at[2].set(dz)


def test_open_loop_misses_and_the_oracle_z_offset_fixes_it(bagel_env, bagel_demos, stepper):
    sampled = bagel_env.sample_placements(jax.random.PRNGKey(11), 30)
    both = jnp.concatenate([jnp.asarray(bagel_env.eval_placements), sampled])
    open_loop, oracle = replay_successes(stepper, bagel_demos, both, ramp_offset)
    # the replay flips bagels near its demo's (and some it throws further); the bar is on the eval set
    assert open_loop[:10].mean() <= 0.3
    assert oracle[:10].all() and oracle[10:].mean() >= 0.95


def _place_bagel(d, placement):
    d.qpos[bf._BAGEL_QPOS:bf._BAGEL_QPOS + 2] = placement


def test_mjx_matches_mujoco_c(bagel_env, expert_runs):
    """The MJX expert's actions replayed in MuJoCo C: the blade's tip follows the same path
    to 1 mm (the bagel's load on the servos included), and the bagel stays where it was put
    in both while the blade slides under it, until the ramp starts.  (After that the
    tumbling bagel is chaotic: the two part by more than the servos do.)"""
    for k in (3, 6, 8):  # the middle and the far end: a long slide under the bagel first
        placement, actions = np.asarray(expert_runs[0][k]), np.asarray(expert_runs[2][k])
        states = jax.tree.map(lambda x: x[k], expert_runs[1])
        tips, qpos = c_replay(bagel_env, placement, actions, _place_bagel)
        np.testing.assert_allclose(np.asarray(states.data.site_xpos[:, 0]), tips, atol=1e-3)
        ramp = np.array([float(bf.tool_targets(placement, t)[2]) for t in range(25)])
        flat = 1 + int(np.argmax(ramp > 0))  # the states before the blade starts to rise
        assert flat >= 5
        for q in (np.asarray(states.data.qpos[:flat]), qpos[:flat]):
            np.testing.assert_allclose(q[:, 4:6], np.broadcast_to(placement, (flat, 2)), atol=1e-3)
        qw, qx, qy, qz = qpos[-1, 7:11]
        assert 1 - 2 * (qx ** 2 + qy ** 2) < bf.FLIPPED_UP_Z  # C flips it too


def test_camera_matches_mujoco_renderer(bagel_env):
    """Random servo poses and bagel poses (upright, tilted, flipped) over the region."""
    rng = np.random.default_rng(2)
    lo, hi = bagel_env.mj_model.jnt_range[:4, 0], bagel_env.mj_model.jnt_range[:4, 1]
    qs = []
    for _ in range(10):
        axis = rng.normal(size=3)
        angle = rng.uniform(0, np.pi)
        quat = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis / np.linalg.norm(axis)])
        centre = [*rng.uniform(-bf.REGION, bf.REGION), bf.REST_HEIGHT]
        qs.append(np.concatenate([rng.uniform(lo, hi), centre, quat]))
    scores = renderer_agreement(bagel_env.mj_model, qs, bagel_env.camera)
    assert scores.min() >= 0.97, scores


def _pale_pixels(frame):
    """Pixels of the bagel's pale underside: bright and warm (the blade is bright and cool)."""
    f = np.asarray(frame, np.int32)
    return int(((f[..., 0] > 160) & (f[..., 1] > 150) & (f[..., 0] - f[..., 2] > 30)).sum())


def test_the_flip_shows_in_pixels(bagel_demos):
    """Before, the camera sees the dark top face; after the flip, the pale underside."""
    for pix in bagel_demos.pixels:
        assert _pale_pixels(pix[0]) < 5
        assert _pale_pixels(pix[-1]) > 40


def test_a_bagel_carried_on_the_blade_is_not_flipped(bagel_env, stepper):
    """The blade slid under the bagel's centre and raised carries it flat: not a success."""
    p = jnp.asarray(bagel_env.eval_placements[3])

    def policy(s):
        x = jnp.minimum(p[0] + 0.02 - bf.HOME_TIP[0], s.data.ctrl[0] + 0.02)  # the tip 2 cm past the centre
        z = jnp.clip((s.t - 12) * 0.005, 0.0, 0.03)
        goal = jnp.stack([x, p[1], z, 0.0])
        return jnp.clip((goal - s.data.ctrl) / jnp.asarray(bagel_env.task.step_size), -1, 1)

    states = jax.tree.map(lambda x: x[0], stepper.rollout(policy, p[None])[0])
    centre, up = np.asarray(states.data.xpos[-1, -1]), np.asarray(states.data.xmat[-1, -1][:, 2])
    assert not bool(states.success[-1])
    assert up[2] > 0.9 and centre[2] > bf.RESTING_HEIGHT  # upright, off the pan


def test_dense_reward_and_success_from_the_pose():
    task = bf.BagelFlip()
    flip = np.diag([1.0, -1.0, -1.0])

    def data(centre, xmat):
        return SimpleNamespace(xpos=jnp.array([centre]), xmat=jnp.array([xmat]))

    resting = [0.05, 0.0, 0.009]
    assert float(task.dense_reward(None, data(resting, flip), None)) == pytest.approx(0.0, abs=1e-6)
    assert float(task.dense_reward(None, data(resting, np.eye(3)), None)) == pytest.approx(-1.0, abs=1e-6)
    assert bool(task.success(None, data(resting, flip), None))
    assert not bool(task.success(None, data(resting, np.eye(3)), None))
    assert not bool(task.success(None, data([0.05, 0.0, 0.06], flip), None))  # still in the air
    outside = [bf.PAN_CENTRE[0] + bf.IN_PAN + 0.01, 0.0, 0.009]
    assert not bool(task.success(None, data(outside, flip), None))
    assert float(task.dense_reward(None, data(outside, flip), None)) == pytest.approx(-0.2, abs=1e-5)


def test_a_demos_file_of_another_width_is_refused(tmp_path, bagel_env):
    t, n = bagel_env.episode_length, 1
    fake = Demos(pixels=np.zeros((n, t + 1) + bagel_env.obs_shape, np.uint8), actions=np.zeros((n, t, 3), np.float32),
                 placements=np.zeros((n, 2), np.float32), success=np.ones(n, bool), task="bagel_flip")
    path = str(tmp_path / "demos.npz")
    save_demos(path, fake)
    with pytest.raises(ValueError, match="actions are 3 wide, task 'bagel_flip' has 4"):
        load_demos(path, bagel_env)
