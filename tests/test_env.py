"""The environment API on peg-in-cup: physics vs MuJoCo C, calibration, purity, bad input."""
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.tasks import peg_in_cup as pic
from tests.calibration import Stepper, c_replay, expert_rollouts, replay_successes


@pytest.fixture(scope="module")
def stepper(peg_env):
    return Stepper(peg_env)


@pytest.fixture(scope="module")
def expert_runs(peg_env, stepper):
    """The expert on the eval placements then 50 sampled ones (peg_demos are the session's)."""
    return expert_rollouts(peg_env, 50, stepper)[0]


def test_expert_succeeds_everywhere(expert_runs, peg_demos):
    assert peg_demos.success.all()
    _, states, actions = expert_runs
    assert bool(states.success[:, -1].all())
    assert float(jnp.abs(actions).max()) <= 1.0


def test_open_loop_needs_adaptation_and_oracle_offset_fixes_it(peg_env, stepper, peg_demos):
    sampled = peg_env.sample_placements(jax.random.PRNGKey(11), 50)
    open_loop, oracle = replay_successes(stepper, peg_demos, jnp.concatenate([jnp.asarray(peg_env.eval_placements), sampled]))
    n = len(peg_env.eval_placements)
    assert open_loop[:n].mean() <= 0.3 and open_loop[n:].mean() <= 0.3
    assert oracle.all()


def test_mjx_matches_mujoco_c(peg_env, expert_runs):
    """Replay the MJX expert's actions in MuJoCo C; tip and joint trajectories agree to 2 mm."""
    placements, states, actions = jax.tree.map(lambda x: x[:3], expert_runs)  # 3 eval placements
    for k in range(len(placements)):
        tips, qpos = c_replay(peg_env, placements[k], actions[k])
        np.testing.assert_allclose(np.asarray(states.data.site_xpos[k, :, 0]), np.array(tips), atol=2e-3)
        np.testing.assert_allclose(np.asarray(states.data.qpos[k]), np.array(qpos), atol=2e-3)
        assert np.linalg.norm(np.array(tips)[-1, :2] - np.asarray(placements[k])) < pic.INNER_RADIUS


def test_random_bound_actions_stay_finite_and_in_scene(peg_env):
    n = 64
    placements = peg_env.sample_placements(jax.random.PRNGKey(3), n)
    keys = jax.random.split(jax.random.PRNGKey(4), n)

    def run(p, key):
        signs = jnp.sign(jax.random.normal(key, (peg_env.episode_length, peg_env.action_size)))
        state = peg_env.reset(key, p)

        def body(s, a):
            s = peg_env.step(s, a)
            return s, (s.data.qpos, s.data.site_xpos[0], s.obs.mean())

        return jax.lax.scan(body, state, signs)[1]

    qpos, tip, obs_mean = jax.jit(jax.vmap(run))(placements, keys)
    assert bool(jnp.isfinite(qpos).all() & jnp.isfinite(tip).all())
    lo, hi = peg_env.mj_model.jnt_range[:, 0], peg_env.mj_model.jnt_range[:, 1]
    assert bool(((qpos >= lo - 0.01) & (qpos <= hi + 0.01)).all())
    assert bool((tip[..., 2] > -0.005).all())  # the peg never goes through the table
    assert bool((obs_mean > 10).all())


def test_purity_and_vmap_equivalence(peg_env):
    p = jnp.asarray(peg_env.eval_placements[:4])
    key = jax.random.PRNGKey(0)
    reset, step = peg_env.reset, peg_env.step  # jitted by Env itself
    a = jnp.array([0.5, -0.3, -0.8])
    s1 = step(reset(key, p[0]), a)
    s2 = step(reset(key, p[0]), a)
    np.testing.assert_array_equal(np.asarray(s1.obs), np.asarray(s2.obs))
    batch = jax.jit(jax.vmap(lambda q: peg_env.step(peg_env.reset(key, q), a)))(p)
    for i in range(4):
        single = step(reset(key, p[i]), a)
        np.testing.assert_allclose(np.asarray(batch.data.qpos[i]), np.asarray(single.data.qpos), rtol=1e-5, atol=1e-6)
        diff = np.abs(np.asarray(batch.obs[i], int) - np.asarray(single.obs, int))
        assert (diff > 1).mean() < 0.001  # float reassociation may flip an edge pixel


def test_frame_stack():
    env = envs.make("peg_in_cup", frame_stack=3, image_size=32)
    s0 = env.reset(jax.random.PRNGKey(0), env.eval_placements[0])
    assert s0.obs.shape == (32, 32, 9) and s0.obs.dtype == jnp.uint8
    s1 = env.step(s0, jnp.array([1.0, 0.0, 0.0]))
    np.testing.assert_array_equal(np.asarray(s1.obs[..., :6]), np.asarray(s0.obs[..., 3:]))


def test_views_side_by_side_keep_the_image_shape():
    env = envs.make("peg_in_cup", views=("front", "side"), image_size=32)
    assert env.views == ("front", "side") and env.camera == "front"
    s = env.reset(jax.random.PRNGKey(0), env.eval_placements[0])
    assert s.obs.shape == (32, 32, 3) and s.obs.dtype == jnp.uint8
    from envs import render as R
    draw = jax.jit(lambda d: [R.render(env.mjx_model, d, c, 32, 32) for c in ("front", "side")])
    front, side = (np.asarray(x, np.float32) for x in draw(s.data))
    halves = [np.round(f.reshape(32, 16, 2, 3).mean(2)) for f in (front, side)]  # column pairs averaged
    np.testing.assert_array_equal(np.asarray(s.obs), np.concatenate(halves, 1).astype(np.uint8))
    assert not np.array_equal(halves[0], halves[1])
    wide = envs.make("peg_in_cup", views=("front", "side"), image_size=32, full_width_views=True)
    w = wide.reset(jax.random.PRNGKey(0), env.eval_placements[0])
    assert w.obs.shape == wide.obs_shape == (32, 64, 3)
    np.testing.assert_array_equal(np.asarray(w.obs), np.concatenate([front, side], 1).astype(np.uint8))
    with pytest.raises(ValueError, match="not found"):
        envs.make("peg_in_cup", views=("front", "nope"))
    with pytest.raises(ValueError, match="divisible"):
        envs.make("peg_in_cup", views=("front", "side", "front"), image_size=32)


def test_render_false_keeps_physics_and_blanks_pixels(peg_env):
    blind = envs.make("peg_in_cup", render=False)
    reset, step = peg_env.reset, peg_env.step
    a = jnp.array([0.5, -0.3, -0.2])
    p = peg_env.eval_placements[2]
    s, b = reset(jax.random.PRNGKey(0), p), blind.reset(jax.random.PRNGKey(0), p)
    s, b = step(s, a), blind.step(b, a)
    np.testing.assert_array_equal(np.asarray(b.data.qpos), np.asarray(s.data.qpos))
    np.testing.assert_array_equal(np.asarray(blind.state_features(b)), np.asarray(peg_env.state_features(s)))
    assert b.obs.shape == s.obs.shape and not np.asarray(b.obs).any() and np.asarray(s.obs).any()
    with pytest.raises(ValueError, match="render=False"):
        from envs.demos import collect_demos
        collect_demos(blind)


def test_api_surface(peg_env):
    assert envs.TASKS == ("peg_in_cup", "peg_in_cup_one_demo", "key_insertion", "bagel_flip", "cube_flip", "bottle_cap",
                          "bill_pick", "light_switch", "drawer_open", "door_open")
    e = peg_env
    assert e.action_size == 3 and e.episode_length == 20
    assert e.demo_placements.shape == (3, 2) and e.eval_placements.shape == (10, 2)
    d = np.linalg.norm(e.eval_placements[:, None] - e.demo_placements[None], axis=-1)
    assert d.min() > 0.015  # disjoint from the demo placements
    np.testing.assert_array_equal(e.guide_mask, [1, 1, 0])
    s = e.reset(jax.random.PRNGKey(0), e.eval_placements[0])
    assert s.obs.shape == (84, 84, 3) and not bool(s.success) and int(s.t) == 0
    assert float(e.dense_reward(s)) < 0


def test_bad_input():
    with pytest.raises(ValueError, match="peg_in_cup"):
        envs.make("no_such_task")
    with pytest.raises(ValueError, match="unknown overrides"):
        envs.make("peg_in_cup", bogus=1)
    with pytest.raises(ValueError, match="outside the region"):
        envs.make("peg_in_cup", eval_placements=np.array([[0.5, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        envs.make("peg_in_cup", demo_placements=np.zeros((3, 3)))
    env = envs.make("peg_in_cup")
    with pytest.raises(ValueError, match="outside"):
        env.validate_placements([[0.0, 0.3]])


def test_dense_reward_is_minus_the_tips_path_to_the_insertion_point():
    """Inside the cup the path is straight; below the rim beside the cup it goes back over
    the rim, so a peg lowered next to the cup scores worse than one resting on the rim."""
    task, cup = pic.PegInCup(), jnp.array([0.5, 0.05])
    reward = lambda x, y, z: float(task.dense_reward(None, SimpleNamespace(site_xpos=jnp.array([[x, y, z]])), cup))
    assert reward(0.5, 0.05, pic.INSERT_HEIGHT) == pytest.approx(0.0, abs=1e-7)
    assert reward(0.51, 0.05, 0.05) == pytest.approx(-(0.01 + 0.05 - pic.INSERT_HEIGHT), abs=1e-6)
    beside, z = 0.5 + pic.INNER_RADIUS + 0.01, pic.INSERT_HEIGHT + 0.005
    path = (beside - 0.5) + (pic.RIM_HEIGHT - z) + (pic.RIM_HEIGHT - pic.INSERT_HEIGHT)
    assert reward(beside, 0.05, z) == pytest.approx(-path, abs=1e-6)
    assert reward(beside, 0.05, pic.RIM_HEIGHT + 0.001) > reward(beside, 0.05, z)


def test_step_is_traced_once_per_process(monkeypatch):
    """Env.step is a nested jit: a second use under the same vmap, and a second program,
    reuse its jaxpr instead of re-running MJX's Python (ARCHITECTURE.md, "Tracing once")."""
    from mujoco import mjx
    env = envs.make("peg_in_cup")  # a fresh env: nothing of its step traced yet
    calls = {"n": 0}
    real_step = mjx.step

    def counting_step(*a, **k):
        calls["n"] += 1
        return real_step(*a, **k)

    monkeypatch.setattr(mjx, "step", counting_step)
    state = jax.eval_shape(jax.vmap(env.reset, in_axes=(None, 0)), jax.random.PRNGKey(0),
                           jnp.asarray(env.eval_placements[:2]))
    act = jnp.zeros((2, env.action_size))
    twice = jax.vmap(lambda s, a: env.step(env.step(s, a), -a))
    jax.eval_shape(twice, state, act)
    jax.eval_shape(jax.vmap(lambda s, a: env.step(s, 2 * a)), state, act)  # another program
    assert calls["n"] == 1
