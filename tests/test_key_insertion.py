"""Key insertion's calibration: the expert, the replayed demo's misses and the oracle
offset within the guided subspace, physics against MuJoCo C, the camera against MuJoCo's
renderer, the success test and the dense reward."""
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.tasks import key_insertion as ki
from tests.calibration import Stepper, c_replay, expert_rollouts, renderer_agreement, replay_successes


@pytest.fixture(scope="module")
def key_env():
    return envs.make("key_insertion")


@pytest.fixture(scope="module")
def stepper(key_env):
    return Stepper(key_env)


@pytest.fixture(scope="module")
def expert_batch(key_env, stepper):
    """The expert on the eval placements, 30 sampled ones and the demo's."""
    return expert_rollouts(key_env, 30, stepper)


@pytest.fixture(scope="module")
def expert_runs(expert_batch):
    return expert_batch[0]


def test_task_facts(key_env):
    assert key_env.action_size == 3 and key_env.episode_length == 15
    assert key_env.demo_placements.shape == (1, 2) and key_env.eval_placements.shape == (10, 2)
    np.testing.assert_allclose(key_env.guide_mask, [0.3, 1.0, 0.0])
    d = np.linalg.norm((key_env.eval_placements - key_env.demo_placements) / ki.TOLERANCE, axis=-1)
    assert d.min() >= 2.0  # twice the tolerance from the demo's
    assert np.all(key_env.placement_high - key_env.placement_low <= 0.0061)  # millimetres


def test_validation_placements_are_as_far_from_the_validation_demo_as_eval_from_the_demo(key_env, stepper):
    """Offsets in tolerances: the task's demo leaves half the validation placements within
    1.3 of it; the validation demo leaves none within 1 and half beyond 2, as the fixed set's
    2.1 to 2.7 from the demo; the expert's demo there goes in."""
    from experiments.diagnostics.sweep import validation_placements
    placements = validation_placements(key_env)
    def offsets(demo):
        return np.linalg.norm((placements - demo) / ki.TOLERANCE, axis=-1)
    assert np.median(offsets(key_env.demo_placements[0])) < 1.5
    far = offsets(key_env.task.validation_demo_placements[0])
    assert far.min() > 1.0 and np.median(far) >= 2.0
    assert np.linalg.norm(placements[:, None] - key_env.eval_placements[None], axis=-1).min() >= key_env.task.validation_distance
    states, _ = stepper.rollout(stepper.env.expert_action, key_env.task.validation_demo_placements)
    assert bool(states.success[:, -1].all())


def test_expert_succeeds_everywhere(expert_batch):
    (_, states, actions), demos = expert_batch
    assert bool(states.success[:, -1].all())
    assert float(jnp.abs(actions).max()) <= 1.0
    assert demos.success.all()


def test_open_loop_misses_and_the_oracle_offset_fixes_it(key_env, stepper, expert_batch):
    sampled = key_env.sample_placements(jax.random.PRNGKey(11), 40)
    both = jnp.concatenate([jnp.asarray(key_env.eval_placements), sampled])
    open_loop, oracle = replay_successes(stepper, expert_batch[1], both)
    # the bar is on the eval set; over the whole region the replay goes in where the lock is
    # within its tolerance of the demo's, about a third of it (the paper's key: 0.3)
    assert open_loop[:10].mean() <= 0.3 and open_loop[10:].mean() <= 0.5
    assert oracle[:10].all() and oracle[10:].mean() >= 0.95


def test_mjx_matches_mujoco_c(key_env, expert_runs):
    """The MJX expert's actions replayed in MuJoCo C: the tip's trajectory agrees to 0.3 mm
    (a tenth of the slot's width) and the key goes in there too."""
    placements, states, actions = jax.tree.map(lambda x: x[:3], expert_runs)
    for k in range(3):
        tips, qpos = c_replay(key_env, placements[k], actions[k])
        np.testing.assert_allclose(np.asarray(states.data.site_xpos[k, :, 0]), tips, atol=3e-4)
        np.testing.assert_allclose(np.asarray(states.data.qpos[k]), qpos, atol=3e-4)
        assert tips[-1, 2] < ki.FACE_HEIGHT - ki.SUCCESS_DEPTH


def test_a_missed_key_rests_on_the_face(key_env, stepper):
    """Pushed down with its tip beside the slot (2.4 mm off along y), the key stays on the
    face: its tip cannot reach the success depth."""
    p = jnp.asarray(key_env.eval_placements[4])
    miss = jnp.array([0.0, 0.0024])

    def policy(s):
        tip = s.data.site_xpos[0]
        xy = (p + miss - tip[:2]) / key_env.task.step_size
        return jnp.clip(jnp.concatenate([xy, -jnp.ones(1)]), -1, 1)

    states = jax.tree.map(lambda x: x[0], stepper.rollout(policy, p[None])[0])
    tip = np.asarray(states.data.site_xpos[-1, 0])
    assert not bool(states.success[-1])
    assert tip[2] > ki.FACE_HEIGHT  # resting on the face, pressed by the servo


def test_camera_matches_mujoco_renderer(key_env):
    rng = np.random.default_rng(2)
    lo, hi = key_env.mj_model.jnt_range[:, 0], key_env.mj_model.jnt_range[:, 1]
    qs = [rng.uniform(lo, hi) for _ in range(10)]
    locks = [np.array([[*rng.uniform(-ki.REGION, ki.REGION, 2), 0.0]]) for _ in range(10)]
    scores = renderer_agreement(key_env.mj_model, qs, key_env.camera, locks)
    assert scores.min() >= 0.97, scores


def test_keyhole_is_visible(key_env):
    """The slot is a dark patch of several pixels in the first frame, and it moves with the lock."""
    frames = [np.asarray(key_env.reset(jax.random.PRNGKey(0), jnp.array(p)).obs) for p in ([-0.003, 0.0], [0.003, 0.0])]
    cols = [np.nonzero((f.sum(-1) < 60).any(0))[0] for f in frames]
    assert all(len(c) >= 8 for c in cols)
    assert cols[1].mean() - cols[0].mean() > 5  # 6 mm is more than 5 pixels


def test_dense_reward_is_minus_the_tips_path():
    task, lock = ki.KeyInsertion(), jnp.array([0.001, -0.002])
    reward = lambda x, y, z: float(task.dense_reward(None, SimpleNamespace(site_xpos=jnp.array([[x, y, z]])), lock))
    assert reward(0.001, -0.002, ki.INSERT_HEIGHT) == pytest.approx(0.0, abs=1e-7)
    above = ki.FACE_HEIGHT + 0.01
    assert reward(0.001, -0.002, above) == pytest.approx(-(above - ki.INSERT_HEIGHT), abs=1e-6)
    # equally near misses along x and y, in units of each axis's tolerance, cost the same
    assert reward(0.001 + ki.TOLERANCE[0], -0.002, above) == pytest.approx(
        reward(0.001, -0.002 + ki.TOLERANCE[1], above), abs=1e-6)
    # below the face beside the slot is worse than resting on it
    assert reward(0.001, 0.0, ki.FACE_HEIGHT - 0.002) < reward(0.001, 0.0, ki.FACE_HEIGHT + 0.001)


def test_first_frames_locate_the_lock_to_half_a_pixel(key_env):
    """The lock moves by less than its size, so its first-frame location is registered
    (fish_jax.object_location): affine in the placement to 0.5 px RMS, at the camera's
    2.5 px per mm along x."""
    from fish_jax.object_location import first_frame_object_pixels
    placements = key_env.sample_placements(jax.random.PRNGKey(5), 24)
    frames = jax.jit(jax.vmap(lambda p: key_env.reset(jax.random.PRNGKey(0), p).obs))(placements)
    px = np.asarray(first_frame_object_pixels(frames))
    a = np.concatenate([np.asarray(placements), np.ones((24, 1))], 1)
    coef = np.linalg.lstsq(a, px, rcond=None)[0]
    rms = np.sqrt(((px - a @ coef) ** 2).mean(0))
    assert rms.max() < 0.5, rms
    assert 2.2 < coef[0, 0] / 1000 < 2.8  # pixels per mm along x
