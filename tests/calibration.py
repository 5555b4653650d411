"""Calibration helpers shared by the tasks' tests: the replayed demo with an oracle offset,
MuJoCo C's replay of MJX actions, the renderer against MuJoCo's own, and random actions
at the bounds."""
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs
from envs import render as R
from envs.demos import demos_from_rollouts
from envs.tasks import hand

OFFSET_SCALE = 0.2  # the residual's reach used by FISH (the authors' offset scale)


def expert_rollouts(env, n_sampled):
    """The expert on the eval placements, `n_sampled` sampled ones (key 7) and the demo
    placements, in one batch (one compile, where `collect_demos` would be another):
    ((placements, states, actions) of the eval and sampled ones, the demos)."""
    placements = jnp.concatenate([jnp.asarray(env.eval_placements),
                                  env.sample_placements(jax.random.PRNGKey(7), n_sampled),
                                  jnp.asarray(env.demo_placements)])
    states, actions = jax.jit(jax.vmap(lambda p: env.rollout(env.expert_action, p)))(placements)
    n = len(env.eval_placements) + n_sampled
    runs = (placements, states, actions)
    return jax.tree.map(lambda x: x[:n], runs), demos_from_rollouts(env, *jax.tree.map(lambda x: x[n:], runs))


def replay_policy(env, demos, wanted=None):
    """Nearest demo (by placement) replayed open-loop, plus `oracle` (0 or 1) x the oracle
    offset within the guided subspace (mask) and the residual's reach: it steers the servo
    targets' accumulated offset from the demo's onto `wanted(placement, demo placement, t)`
    [A] after step t (default: the xy targets shifted by the placements' difference).

    The flag is an argument of the one compiled program, not two programs."""
    acts, plc = jnp.asarray(demos.actions), jnp.asarray(demos.placements)
    s = jnp.asarray(env.task.step_size)
    demo_ctrl = jnp.cumsum(acts * s, axis=1) - acts * s  # servo targets before step t
    if wanted is None:
        wanted = lambda p, q, t: jnp.concatenate([p - q, jnp.zeros(env.action_size - 2)])

    def run(placement, oracle):
        i = jnp.argmin(jnp.linalg.norm(plc - placement, axis=1))

        def policy(state):
            t = jnp.minimum(state.t, env.episode_length - 1)
            done = state.data.ctrl - demo_ctrl[i, t]
            goal = wanted(placement, plc[i], t.astype(jnp.float32))
            off = jnp.clip((goal - done) / (OFFSET_SCALE * s), -1, 1) * env.guide_mask
            return jnp.clip(acts[i, t] + OFFSET_SCALE * off * oracle, -1, 1)

        states, _ = env.rollout(policy, placement)
        return states.success[-1]

    return jax.jit(jax.vmap(run, in_axes=(0, None)))


def start_pose_replays(env, demos, n_sampled=40):
    """The Stretch tasks' replayed `demos` without and with the oracle offset, on the eval start
    poses then `n_sampled` sampled ones (key 11): success arrays (open_loop, oracle).  The
    servo targets start at the start pose, so the oracle steers their offset from the
    demo's onto the demo's own start pose: the commanded path is the demo's."""
    axes = np.asarray(env.task.placement_axes)
    wanted = lambda p, q, t: jnp.zeros(env.action_size).at[axes].set(q)
    replay = replay_policy(env, demos, wanted)
    both = jnp.concatenate([jnp.asarray(env.eval_placements), env.sample_placements(jax.random.PRNGKey(11), n_sampled)])
    return np.asarray(replay(both, 0.0)), np.asarray(replay(both, 1.0))


def c_replay(env, placement, actions, set_placement=None):
    """MuJoCo C's replay of `actions` at `placement` (by default a mocap xy placement;
    `set_placement(data, placement)` for another kind): the tip site's and the joints'
    trajectories [T+1, 3], [T+1, nq]."""
    m = env.mj_model
    d = mujoco.MjData(m)
    if set_placement is None:
        d.mocap_pos[0, :2] = np.asarray(placement)
    else:
        set_placement(d, np.asarray(placement))
    mujoco.mj_forward(m, d)
    tips, qpos = [d.site_xpos[0].copy()], [d.qpos.copy()]
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    for a in np.asarray(actions):
        d.ctrl[:] = np.clip(d.ctrl + env.task.step_size * a, lo, hi)
        for _ in range(env.task.substeps):
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        tips.append(d.site_xpos[0].copy())
        qpos.append(d.qpos.copy())
    return np.array(tips), np.array(qpos)


def mujoco_renderer(model, h, w):
    try:
        r = mujoco.Renderer(model, h, w)
    except Exception as e:  # no GL available
        if os.environ.get("CI"):
            raise
        pytest.skip(f"MuJoCo renderer unavailable: {e}")
    r.enable_segmentation_rendering()
    return r


def reference_ids(renderer, data, camera):
    renderer.update_scene(data, camera=camera)
    seg = renderer.render()
    return np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)


def renderer_agreement(mj_model, qpos_list, camera, mocap_list=None, size=84):
    """Per configuration, the fraction of pixels where our renderer's geom id equals
    MuJoCo's own segmentation."""
    mjx_model = mjx.put_model(mj_model)
    seg = jax.jit(lambda d: R.segmentation(mjx_model, d, camera, size, size))
    ren = mujoco_renderer(mj_model, size, size)
    data = mujoco.MjData(mj_model)
    scores = []
    for i, q in enumerate(qpos_list):
        data.qpos[:] = q
        if mocap_list is not None:
            data.mocap_pos[:] = mocap_list[i]
        mujoco.mj_forward(mj_model, data)
        ref = reference_ids(ren, data, camera)
        ours = np.asarray(seg(mjx.put_data(mj_model, data)))
        scores.append((ours == ref).mean())
        assert len(np.unique(ref)) > 2  # the view is not empty
    ren.close()
    return np.array(scores)


def assert_random_bound_actions_stay_finite(task_name, n=64, n_joints=hand.N_JOINTS, slack=0.05):
    """A task's `n` sampled placements in one vmapped batch (the batch that hung XLA:CPU
    with the implicitfast integrator, docs/cube-flip.md), each a full episode of random
    actions at the bounds: every state finite, the robot's first `n_joints` joints (the
    hand's 16 by default) within `slack` (rad or m) of their ranges."""
    env = envs.make(task_name, render=False)
    placements = env.sample_placements(jax.random.PRNGKey(3), n)
    keys = jax.random.split(jax.random.PRNGKey(4), n)

    def run(p, key):
        signs = jnp.sign(jax.random.normal(key, (env.episode_length, env.action_size)))
        state = env.reset(key, p)

        def body(s, a):
            s = env.step(s, a)
            return s, (s.data.qpos, s.data.qvel)

        return jax.lax.scan(body, state, signs)[1]

    qpos, qvel = jax.jit(jax.vmap(run))(placements, keys)
    assert qpos.shape[0] == n
    assert bool(jnp.isfinite(qpos).all() & jnp.isfinite(qvel).all())
    lo, hi = env.mj_model.jnt_range[:n_joints, 0], env.mj_model.jnt_range[:n_joints, 1]
    assert bool(((qpos[..., :n_joints] >= lo - slack) & (qpos[..., :n_joints] <= hi + slack)).all())
