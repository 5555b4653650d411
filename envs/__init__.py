"""MJX scenes, the pure-JAX renderer, scripted experts and demonstrations."""
from __future__ import annotations

import contextlib
import dataclasses
import io
import sys


def _import_mjx_quietly():
    """Import mujoco.mjx without the lines its optional GPU backend (Warp) prints when it is
    absent ("Failed to import warp: ..."); anything else it prints passes through."""
    captured = io.StringIO()
    with contextlib.redirect_stdout(captured):
        from mujoco import mjx  # noqa: F401
    for line in captured.getvalue().splitlines():
        if not line.startswith(("Failed to import warp:", "Failed to import mujoco_warp:")):
            print(line, file=sys.stdout)


_import_mjx_quietly()

from envs import cpu_cholesky as _cpu_cholesky

_cpu_cholesky.install()  # before any program is compiled: MJX's batched factorisations

from envs.core import Env, State, Task, validate_placements
from envs.tasks import REGISTRY as _TASKS

TASKS = tuple(_TASKS)

_ENV_KEYS = {"image_size", "frame_stack", "solver_iterations", "ls_iterations", "render", "shadows", "views", "full_width_views"}


def make(name: str, **overrides) -> Env:
    """Build a task's `Env`.  Overrides go to the Env (image_size, frame_stack, ...) or the Task's fields."""
    if name not in _TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    env_kwargs = {k: overrides.pop(k) for k in list(overrides) if k in _ENV_KEYS}
    task_cls = _TASKS[name]
    fields = {f.name for f in dataclasses.fields(task_cls)}
    unknown = set(overrides) - fields
    if unknown:
        raise ValueError(f"unknown overrides for {name!r}: {sorted(unknown)}; "
                         f"valid: {sorted(fields | _ENV_KEYS)}")
    return Env(task_cls(**overrides), **env_kwargs)


__all__ = ["Env", "State", "Task", "TASKS", "make", "validate_placements"]
