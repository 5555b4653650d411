"""Calibration helpers shared by the tasks' tests: rollouts over one compiled step, the
replayed demo with an oracle offset, MuJoCo C's replay of MJX actions, the renderer against
MuJoCo's own, and random actions at the bounds."""
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import render as R
from envs.core import Env
from envs.demos import demos_from_rollouts
from envs.tasks import hand

OFFSET_SCALE = 0.2  # the residual's reach used by FISH (the authors' offset scale)


class Stepper:
    """A task's rollouts driven from Python over its batched `reset` and `step`, compiled
    once at batch `size` and without the renderer.

    MJX's step is most of the compile of any program that rolls a scene out; a test
    file's rollouts (the expert, the replays, near misses, random actions) share this one
    compiled step instead of compiling it once per scanned rollout program
    (docs/test-suite.md). Episodes run in chunks of `size`, the last padded with its
    last placement."""

    def __init__(self, env: Env, size: int = 8):
        self.env = Env(env.task, render=False, image_size=env.image_size)
        self.size = size
        blind = self.env
        self._reset = jax.jit(jax.vmap(lambda p: blind.reset(jax.random.PRNGKey(0), p)))
        self._step = jax.jit(jax.vmap(blind.step))

    def rollout(self, policy, placements, per_episode=None, keep=None):
        """`policy(state) -> action`, or `policy(state, x)` with `x` the episode's row of
        `per_episode`, for one episode from each of `placements` [N, P]: (`keep(states)` of
        each step's batch of states (default: the states) stacked over [N, T + 1], actions
        [N, T, A]), as `jax.vmap(env.rollout)` gives; `obs` is black."""
        placements = jnp.asarray(placements, jnp.float32)
        n = len(placements)
        extra = jnp.zeros(n) if per_episode is None else per_episode
        act = jax.jit(jax.vmap(policy if per_episode is not None else lambda s, _: policy(s)))
        keep = keep or (lambda s: s)
        pad = -n % self.size
        fill = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)])
        placements, extra = fill(placements), jax.tree.map(fill, extra)
        chunks = []
        for i in range(0, n + pad, self.size):
            state = self._reset(placements[i:i + self.size])
            x = jax.tree.map(lambda a: a[i:i + self.size], extra)
            kept, actions = [keep(state)], []
            for _ in range(self.env.episode_length):
                a = act(state, x)
                state = self._step(state, a)
                kept.append(keep(state))
                actions.append(a)
            chunks.append((jax.tree.map(lambda *t: jnp.stack(t, 1), *kept), jnp.stack(actions, 1)))
        return jax.tree.map(lambda *c: jnp.concatenate(c)[:n], *chunks)


def expert_rollouts(env, n_sampled, stepper):
    """The expert on the eval placements, `n_sampled` sampled ones (key 7) and the demo
    placements, in one `stepper` rollout: ((placements, states, actions) of the eval and
    sampled ones, the demos, their pixels rendered by `env` from the demo states)."""
    placements = jnp.concatenate([jnp.asarray(env.eval_placements),
                                  env.sample_placements(jax.random.PRNGKey(7), n_sampled),
                                  jnp.asarray(env.demo_placements)])
    states, actions = stepper.rollout(stepper.env.expert_action, placements)
    n = len(env.eval_placements) + n_sampled
    demo_states = jax.tree.map(lambda x: x[n:], states)
    demo_states = demo_states.replace(obs=jax.jit(jax.vmap(jax.vmap(env.render_frame)))(demo_states.data))
    runs = (placements[:n], jax.tree.map(lambda x: x[:n], states), actions[:n])
    return runs, demos_from_rollouts(env, placements[n:], demo_states, actions[n:])


def replay_successes(stepper, demos, placements, wanted=None):
    """Nearest demo (by placement) replayed open-loop, then with the oracle offset within
    the guided subspace (mask) and the residual's reach: it steers the servo targets'
    accumulated offset from the demo's onto `wanted(placement, demo placement, t)` [A]
    after step t (default: the xy targets shifted by the placements' difference).  Both
    in one `stepper` rollout; the final successes (open_loop [N], oracle [N])."""
    env = stepper.env
    acts, plc = jnp.asarray(demos.actions), jnp.asarray(demos.placements)
    s = jnp.asarray(env.task.step_size)
    demo_ctrl = jnp.cumsum(acts * s, axis=1) - acts * s  # servo targets before step t
    if wanted is None:
        wanted = lambda p, q, t: jnp.concatenate([p - q, jnp.zeros(env.action_size - 2)])

    def policy(state, oracle):
        i = jnp.argmin(jnp.linalg.norm(plc - state.placement, axis=1))
        t = jnp.minimum(state.t, env.episode_length - 1)
        done = state.data.ctrl - demo_ctrl[i, t]
        goal = wanted(state.placement, plc[i], t.astype(jnp.float32))
        off = jnp.clip((goal - done) / (OFFSET_SCALE * s), -1, 1) * env.guide_mask
        return jnp.clip(acts[i, t] + OFFSET_SCALE * off * oracle, -1, 1)

    placements = jnp.asarray(placements, jnp.float32)
    n = len(placements)
    success, _ = stepper.rollout(policy, jnp.concatenate([placements, placements]),
                                 per_episode=jnp.repeat(jnp.array([0.0, 1.0]), n), keep=lambda st: st.success)
    final = np.asarray(success[:, -1])
    return final[:n], final[n:]


def start_pose_replays(stepper, demos, n_sampled=40):
    """The Stretch tasks' replayed `demos` without and with the oracle offset, on the eval start
    poses then `n_sampled` sampled ones (key 11): success arrays (open_loop, oracle).  The
    servo targets start at the start pose, so the oracle steers their offset from the
    demo's onto the demo's own start pose: the commanded path is the demo's."""
    env = stepper.env
    axes = np.asarray(env.task.placement_axes)
    wanted = lambda p, q, t: jnp.zeros(env.action_size).at[axes].set(q)
    both = jnp.concatenate([jnp.asarray(env.eval_placements), env.sample_placements(jax.random.PRNGKey(11), n_sampled)])
    return replay_successes(stepper, demos, both, wanted)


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


def assert_random_bound_actions_stay_finite(stepper, n=64, n_joints=hand.N_JOINTS, slack=0.05):
    """`n` sampled placements of `stepper`'s task, each a full episode of random actions at
    the bounds: every state finite, the robot's first `n_joints` joints (the hand's 16 by
    default) within `slack` (rad or m) of their ranges.  (The batch of 64 that hung
    XLA:CPU with the implicitfast integrator, docs/cube-flip.md, is guarded by
    tests/test_cpu_cholesky.py.)"""
    env = stepper.env
    placements = env.sample_placements(jax.random.PRNGKey(3), n)
    keys = jax.random.split(jax.random.PRNGKey(4), n)
    signs = jax.vmap(lambda k: jnp.sign(jax.random.normal(k, (env.episode_length, env.action_size))))(keys)
    qpos, qvel = stepper.rollout(lambda s, a: a[s.t], placements, per_episode=signs,
                                 keep=lambda s: (s.data.qpos, s.data.qvel))[0]
    assert qpos.shape[0] == n
    assert bool(jnp.isfinite(qpos).all() & jnp.isfinite(qvel).all())
    lo, hi = env.mj_model.jnt_range[:n_joints, 0], env.mj_model.jnt_range[:n_joints, 1]
    assert bool(((qpos[..., :n_joints] >= lo - slack) & (qpos[..., :n_joints] <= hi + slack)).all())
