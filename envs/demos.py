"""Scripted demonstrations: roll the expert out, save and load validated .npz files."""
from __future__ import annotations

import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.core import Env


class Demos(NamedTuple):
    """pixels uint8[N, T+1, H, W, C], actions float32[N, T, A], placements [N, P], success bool[N]."""
    pixels: np.ndarray
    actions: np.ndarray
    placements: np.ndarray
    success: np.ndarray
    task: str


def collect_demos(env: Env, placements=None) -> Demos:
    """Roll the scripted expert out on `placements` (default: the task's demo placements)."""
    if not env.render:
        raise ValueError("collect_demos needs a rendering env (this one was made with render=False)")
    placements = env.demo_placements if placements is None else env.validate_placements(placements)
    roll = jax.jit(jax.vmap(lambda p: env.rollout(env.expert_action, p)))
    states, actions = roll(jnp.asarray(placements))
    return demos_from_rollouts(env, placements, states, actions)


def demos_from_rollouts(env: Env, placements, states, actions) -> Demos:
    """Demos from a batch of the expert's rollouts (`env.rollout`'s states and actions) at `placements`."""
    return Demos(pixels=np.asarray(states.obs), actions=np.asarray(actions, np.float32),
                 placements=np.asarray(placements, np.float32), success=np.asarray(states.success[:, -1]),
                 task=env.name)


def save_demos(path: str, demos: Demos) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp.npz"  # written beside and renamed: a reader never sees half a file
    np.savez_compressed(tmp, pixels=demos.pixels, actions=demos.actions, placements=demos.placements,
                        success=demos.success, task=np.array(demos.task))
    os.replace(tmp, path)


def load_demos(path: str, env: Env) -> Demos:
    """Load and validate demos for `env`; raises ValueError with a one-line reason if malformed."""
    try:
        with np.load(path, allow_pickle=False) as f:
            fields = {k: f[k] for k in f.files}
    except FileNotFoundError:
        raise ValueError(f"demos file {path!r} does not exist") from None
    except Exception as e:  # zip/pickle/format errors
        raise ValueError(f"demos file {path!r} is not a readable .npz ({type(e).__name__}: {e})") from None
    missing = {"pixels", "actions", "placements", "success", "task"} - set(fields)
    if missing:
        raise ValueError(f"demos file {path!r} lacks fields {sorted(missing)}")
    task = str(fields["task"])
    if task != env.name:
        raise ValueError(f"demos file {path!r} is for task {task!r}, not {env.name!r}")
    pix, act, plc, suc = fields["pixels"], fields["actions"], fields["placements"], fields["success"]
    n, t, a = len(act), env.episode_length, env.action_size
    if act.ndim == 3 and act.shape[2] != a:
        raise ValueError(f"demos file {path!r}: actions are {act.shape[2]} wide, task {env.name!r} has {a}")
    if act.ndim == 3 and act.shape[1] != t:
        raise ValueError(f"demos file {path!r}: episodes of {act.shape[1]} steps, task {env.name!r} has {t}")
    expect = {"pixels": ((n, t + 1) + env.obs_shape, np.uint8), "actions": ((n, t, a), None),
              "success": ((n,), None)}
    for name, (shape, dtype) in expect.items():
        arr = fields[name]
        if arr.shape != shape:
            raise ValueError(f"demos file {path!r}: {name} has shape {arr.shape}, expected {shape}")
        if dtype is not None and arr.dtype != dtype:
            raise ValueError(f"demos file {path!r}: {name} has dtype {arr.dtype}, expected {np.dtype(dtype)}")
    if n < 1:
        raise ValueError(f"demos file {path!r} holds no demonstrations")
    if not np.issubdtype(act.dtype, np.floating) or not np.all(np.isfinite(act)):
        raise ValueError(f"demos file {path!r}: actions must be finite floats")
    if np.abs(act).max() > 1 + 1e-5:
        raise ValueError(f"demos file {path!r}: actions exceed the action bounds [-1, 1]")
    plc = env.validate_placements(plc, what=f"placements in demos file {path!r}")
    if len(plc) != n:
        raise ValueError(f"demos file {path!r}: {len(plc)} placements for {n} demonstrations")
    return Demos(pixels=pix, actions=act.astype(np.float32), placements=plc, success=suc.astype(bool), task=task)


def demo_state_features(env: Env, demos: Demos) -> np.ndarray:
    """Privileged state features [N, T+1, F] of the demos, by replaying their actions at
    their placements (resets and steps are deterministic)."""
    def replay(placement, actions):
        s0 = env.reset(jax.random.PRNGKey(0), placement)
        states = jax.lax.scan(lambda s, a: (env.step(s, a),) * 2, s0, actions)[1]
        return jnp.concatenate([env.state_features(s0)[None], jax.vmap(env.state_features)(states)])

    return np.asarray(jax.jit(jax.vmap(replay))(jnp.asarray(demos.placements), jnp.asarray(demos.actions)))
