"""Glue between envs/ and fish_jax/: adapters, demo and phase-1 caches, checkpoints."""
from __future__ import annotations

import hashlib
import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np

from envs import Env
from envs.demos import collect_demos, load_demos, save_demos
from fish_jax.recipes import TaskFacts
from fish_jax.train import Demos, EnvFns

DEFAULT_CACHE = os.environ.get("FISH_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", "cache"))


def task_facts(env: Env) -> TaskFacts:
    """What the paper sets per task and a recipe reads, off the env's Task."""
    return TaskFacts(base_policy=env.task.base_policy, seed_frames=env.task.seed_frames, bc_steps=env.task.bc_steps)


def env_fns(env: Env) -> EnvFns:
    return EnvFns(reset=env.reset, step=env.step, obs=lambda s: s.obs, success=lambda s: s.success,
                  dense_reward=env.dense_reward, sample_placements=env.sample_placements,
                  eval_placements=env.eval_placements, episode_length=env.episode_length,
                  action_size=env.action_size, guide_mask=env.guide_mask,
                  semi_guide_mask=env.semi_guide_mask)


def train_inputs(env: Env, demos, cfg) -> tuple[EnvFns, Demos]:
    """The EnvFns and Demos `make_train` needs for `cfg`: the env's and the demos' pixels, or
    with the identity encoder the state diagnostic's adapter (experiments.diagnostics.state)."""
    if cfg.encoder == "identity":
        from experiments.diagnostics.state import state_observation
        return state_observation(env, demos)
    return env_fns(env), as_train_demos(demos)


def scene_digest(env: Env) -> str:
    """A digest of the task's full definition and the env's views: what the scripted demos are made from."""
    return hashlib.sha1(repr((env.task, env.image_size, env.frame_stack, env.shadows)
                             + ((env.views,) if len(env.views) > 1 else ())
                             + (('full',) if env.full_width_views else ())).encode()).hexdigest()[:10]


def demos_cache_path(env: Env, cache_dir: str = DEFAULT_CACHE) -> str:
    """Where `get_demos` caches the scripted demos, keyed by the task's full definition."""
    return os.path.join(cache_dir, env.name, f"demos_{env.image_size}px_fs{env.frame_stack}_{scene_digest(env)}.npz")


def demos_source(env: Env, path: str | None, demos) -> str:
    """What names a run's demos across machines: "expert <scene digest>" for the scripted
    expert's (another CPU rounds their pixels and actions differently, so their bytes
    differ while their definition does not), "file <demos_digest>" for a --demos file."""
    return f"file {demos_digest(demos)}" if path is not None else f"expert {scene_digest(env)}"


def get_demos(env: Env, path: str | None = None, cache_dir: str = DEFAULT_CACHE):
    """Demos from `path` (validated) or the cache (made on first use)."""
    if path is not None:
        return load_demos(path, env)
    cached = demos_cache_path(env, cache_dir)
    if os.path.exists(cached):
        return load_demos(cached, env)
    demos = collect_demos(env)
    if jax.process_index() == 0:  # of several processes, one writes
        save_demos(cached, demos)
    return demos


def seed_keys(seeds):
    """Per-seed PRNG keys and their (phase-1, phase-2) halves; the BC cache depends on this."""
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    k_bc, k_rl = jax.vmap(jax.random.split, out_axes=1)(keys)
    return keys, k_bc, k_rl


def as_train_demos(demos) -> Demos:
    return Demos(pixels=jnp.asarray(demos.pixels), actions=jnp.asarray(demos.actions))


def demos_digest(demos) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(demos.actions).tobytes())
    h.update(np.ascontiguousarray(demos.pixels[:, ::5]).tobytes())
    return h.hexdigest()[:10]


# -- pytree <-> orbax checkpoints -----------------------------------------------------

def _checkpointer():
    import orbax.checkpoint as ocp
    if jax.process_count() == 1:
        return ocp.StandardCheckpointer()
    # Of several processes, each reads and writes host arrays on its own (process 0
    # writes): no barriers with the others.
    me = jax.process_index()
    return ocp.StandardCheckpointer(multiprocessing_options=ocp.options.MultiprocessingOptions(
        primary_host=me, active_processes={me}))


def save_tree(path: str, tree, meta: dict | None = None) -> None:
    """Save a pytree's leaves with orbax (atomically: written beside, then renamed).  Orbax
    refuses empty arrays: an empty leaf is stored as its shape, and `load_tree` makes it again."""
    path = os.path.abspath(path)
    leaves = {f"leaf_{i:04d}": np.asarray(x) if np.size(x) else np.asarray(np.shape(x), np.int64)
              for i, x in enumerate(jax.tree.leaves(tree))}
    tmp = path + ".tmp"
    if os.path.exists(tmp):
        shutil.rmtree(tmp)
    ck = _checkpointer()
    ck.save(os.path.join(tmp, "state"), leaves)
    ck.wait_until_finished()
    with open(os.path.join(tmp, "meta.json"), "w") as f:
        json.dump(meta or {}, f)
    if os.path.exists(path):
        shutil.rmtree(path)
    os.rename(tmp, path)


def load_tree(path: str, like, check_meta=None):
    """Restore into the structure of `like`; CheckpointError (files untouched) if corrupt or mismatched.
    `check_meta(meta) -> str` names what in the checkpoint's meta does not match this run ("" if nothing)."""
    path = os.path.abspath(path)
    try:
        with open(os.path.join(path, "meta.json")) as f:
            meta = json.load(f)
        raw = _checkpointer().restore(os.path.join(path, "state"))
    except Exception as e:
        raise CheckpointError(f"checkpoint {path} is unreadable or corrupt ({type(e).__name__}: "
                         f"{str(e).splitlines()[0][:200] if str(e) else ''})") from None
    problem = check_meta(meta) if check_meta else ""
    if problem:
        raise CheckpointError(f"checkpoint {path} does not match this run: {problem}")
    ref, treedef = jax.tree.flatten(like)
    if len(raw) != len(ref):
        raise CheckpointError(f"checkpoint {path} has {len(raw)} arrays, this run expects {len(ref)}")
    leaves = []
    for i, r in enumerate(ref):
        x = np.asarray(raw[f"leaf_{i:04d}"])
        if np.size(r) == 0 and x.shape == (len(np.shape(r)),) and tuple(x) == tuple(np.shape(r)):
            x = np.zeros(np.shape(r))  # an empty leaf, stored as its shape
        if x.shape != tuple(np.shape(r)):
            raise CheckpointError(f"checkpoint {path}: array {i} has shape {x.shape}, this run expects {np.shape(r)}")
        leaves.append(jnp.asarray(x, dtype=r.dtype))
    return jax.tree.unflatten(treedef, leaves), meta


class CheckpointError(ValueError):
    """A checkpoint that cannot be used for this run (corrupt, or from another config)."""


def bootstrap_ci(values, n_boot: int = 10000, seed: int = 0):
    """Mean and percentile-bootstrap 95% CI of per-seed values."""
    v = np.asarray(values, float)
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), (n_boot, len(v)))].mean(1)
    return float(v.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def machine() -> dict:
    """What a run's floats depend on beyond its config: the CPU model and the library
    versions (XLA:CPU compiles for the processor it runs on; README, "What reproduces")."""
    import platform

    import jaxlib
    import mujoco
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(l.split(":", 1)[1].strip() for l in f if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "mujoco": mujoco.__version__}

