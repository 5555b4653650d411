"""Task-agnostic environment core: the `State` pytree and the `Env` built from a `Task`.

An `Env` holds only static things (models, shapes, placement sets) and exposes pure
functions of arrays: `reset(rng, placement)` and `step(state, action)` are jit- and
vmap-safe.  A `Task` (one module per task) supplies the scene and the task-specific
pieces: how a placement enters the physics state, how an action in [-1, 1]^A becomes
controls, success, the scripted expert and the privileged dense reward.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from envs import render as renderer


@struct.dataclass
class State:
    """One environment's state.  `obs` is uint8[H, W, 3 * frame_stack], newest frame last."""
    data: mjx.Data
    obs: jax.Array
    success: jax.Array  # bool, judged on the current physics state
    t: jax.Array  # int32 step index, 0 after reset
    placement: jax.Array


@dataclasses.dataclass(frozen=True)
class Task:
    """Static description of one task; subclasses fill the hooks below."""
    name: str
    xml: str
    camera: str
    action_size: int
    episode_length: int
    substeps: int
    guide_mask: np.ndarray
    placement_low: np.ndarray
    placement_high: np.ndarray
    demo_placements: np.ndarray
    eval_placements: np.ndarray
    base_policy: str  # default FISH base: "vinn" | "openloop"
    # (name, "<camera .../>") pairs put into the scene only when a view asks for them, so
    # the default scene (and every number computed on it) stays as it was
    extra_cameras: tuple = ()
    # The semi-guided offsets' subspace (the paper's Table 2); None: the guided axes at full weight.
    semi_guide_mask: np.ndarray | None = None
    # The paper's per-task schedule: online frames before the first update, BC steps.
    seed_frames: int = 260
    bc_steps: int = 1000
    # How far validation placements keep from every fixed evaluation placement (metres):
    # tuning never sees the reported set (experiments.diagnostics.sweep).
    validation_distance: float = 0.02
    # Demo placements for the validation sweep, when the task's own leave no validation
    # placement far from a demo (bagel flip); None: the task's demos.  Out of repr, so the
    # demos' cache key stays the task's.
    validation_demo_placements: np.ndarray | None = dataclasses.field(default=None, repr=False)

    def apply_placement(self, mj_model, mjx_model, data: mjx.Data, placement) -> mjx.Data:
        raise NotImplementedError

    def action_to_ctrl(self, mjx_model, data: mjx.Data, action) -> jax.Array:
        raise NotImplementedError

    def success(self, mjx_model, data: mjx.Data, placement) -> jax.Array:
        raise NotImplementedError

    def expert_action(self, mjx_model, data: mjx.Data, placement, t) -> jax.Array:
        raise NotImplementedError

    def dense_reward(self, mjx_model, data: mjx.Data, placement) -> jax.Array:
        raise NotImplementedError

    def state_features(self, mjx_model, data: mjx.Data, placement) -> jax.Array:
        """Privileged low-dimensional state [F] (the perception-free diagnostic only)."""
        raise NotImplementedError(f"task {self.name!r} defines no privileged state features")

    def object_position(self, mjx_model, data: mjx.Data, placement) -> jax.Array:
        """The placed object's xy on the table now (diagnostics only): its placement, for an
        object that stays where it was placed."""
        return jnp.asarray(placement)


class DeltaTargetTask(Task):
    """A task whose action in [-1, 1]^A moves its position servos' targets by `step_size` per
    unit (a scalar, or one per actuator), clipped to their ranges: a residual's offset
    accumulates over the episode.  A subclass declares `step_size` among its fields."""

    def action_to_ctrl(self, mjx_model, data, action):
        lo, hi = mjx_model.actuator_ctrlrange[:, 0], mjx_model.actuator_ctrlrange[:, 1]
        return jnp.clip(data.ctrl + self.step_size * action, lo, hi)


def validate_placements(task: Task, placements, *, what: str = "placements") -> np.ndarray:
    """Check concrete placements against the task's shape and region; returns float32 [N, P]."""
    arr = np.asarray(placements, dtype=np.float64)
    p = task.placement_low.shape[0]
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != p:
        raise ValueError(f"{what} for task {task.name!r} must have shape [N, {p}] (or [{p}]), "
                         f"got {np.shape(placements)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} for task {task.name!r} contain non-finite values")
    tol = 1e-6
    bad = np.any((arr < task.placement_low - tol) | (arr > task.placement_high + tol), axis=1)
    if bad.any():
        raise ValueError(f"{what} for task {task.name!r}: {int(bad.sum())} of {len(arr)} lie outside the "
                         f"region [{task.placement_low.tolist()}, {task.placement_high.tolist()}], "
                         f"first: {arr[bad][0].tolist()}")
    return arr.astype(np.float32)


class Env:
    """A task bound to its MuJoCo/MJX models, image size and frame stack."""

    def __init__(self, task: Task, *, image_size: int = 84, frame_stack: int = 1,
                 solver_iterations: int = 5, ls_iterations: int = 8, render: bool = True,
                 shadows: bool = False, views: tuple | None = None, full_width_views: bool = False):
        if frame_stack < 1:
            raise ValueError(f"frame_stack must be >= 1, got {frame_stack}")
        self.task = task
        self.name = task.name
        self.image_size = int(image_size)
        self.frame_stack = int(frame_stack)
        # render=False leaves `obs` a black image: for runs that read only privileged
        # state (the state diagnostic), where the ray caster would be wasted work.
        self.render = bool(render)
        # Hard shadows from the scene's lights, as MuJoCo's renderer draws them (a depth
        # cue for a single external camera).  Off by default: a probe found
        # the BC encoder no better at locating the peg with them (ARCHITECTURE.md).
        self.shadows = bool(shadows)
        self.views = tuple(views) if views else (task.camera,)
        xml = task.xml
        for name, camera_xml in task.extra_cameras:
            if name in self.views:
                xml = xml.replace("<worldbody>", "<worldbody>\n    " + camera_xml, 1)
        mj_model = mujoco.MjModel.from_xml_string(xml)
        mj_model.opt.iterations = solver_iterations
        mj_model.opt.ls_iterations = ls_iterations
        mj_model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
        self.mj_model = mj_model
        self.mjx_model = mjx.put_model(mj_model, device=jax.local_devices()[0])  # MJX's default is process 0's
        self.camera = task.camera
        self.camera_id = renderer.camera_id(self.mjx_model, task.camera)
        # Cameras side by side in one image: each is rendered at the full image size and
        # averaged over groups of len(views) columns, so the observation keeps its shape
        # (and the encoder its cost) and each view its field of view.  A second view
        # resolves what one camera cannot: motion along its line of sight.  With
        # `full_width_views` each keeps all its columns (the image is len(views) times wider).
        self.full_width_views = bool(full_width_views) and len(self.views) > 1
        if self.image_size % len(self.views) and not self.full_width_views:
            raise ValueError(f"image_size {self.image_size} is not divisible by the {len(self.views)} views")
        self.view_ids = tuple(renderer.camera_id(self.mjx_model, v) for v in self.views)
        self.action_size = task.action_size
        self.episode_length = task.episode_length
        self.guide_mask = np.asarray(task.guide_mask, np.float32)
        self.semi_guide_mask = None if task.semi_guide_mask is None else np.asarray(task.semi_guide_mask, np.float32)
        self.demo_placements = validate_placements(task, task.demo_placements, what="demo placements")
        self.eval_placements = validate_placements(task, task.eval_placements, what="eval placements")
        self.placement_low = np.asarray(task.placement_low, np.float32)
        self.placement_high = np.asarray(task.placement_high, np.float32)
        width = self.image_size * (len(self.views) if self.full_width_views else 1)
        self.obs_shape = (self.image_size, width, 3 * self.frame_stack)
        # reset and step as nested jits: every program of a run (demos, reward check, training
        # rounds, evaluation) reuses their one traced jaxpr, and vmap its batched form, instead
        # of re-tracing MJX's Python each time (ARCHITECTURE.md, "Tracing once").
        self.reset = jax.jit(self.reset)
        self.step = jax.jit(self.step)

    # -- pure functions -------------------------------------------------------------
    def render_frame(self, data: mjx.Data) -> jax.Array:
        """The observation camera's uint8[H, W, 3] image of `data` (kinematics must be current)."""
        if not self.render:
            return jnp.zeros(self.obs_shape[:2] + (3,), jnp.uint8)
        size, n = self.image_size, len(self.views)
        frames = [renderer.render(self.mjx_model, data, cid, size, size, shadows=self.shadows) for cid in self.view_ids]
        if n == 1:
            return frames[0]
        if self.full_width_views:
            return jnp.concatenate(frames, axis=1)
        narrow = [f.reshape(size, size // n, n, 3).astype(jnp.float32).mean(2) for f in frames]
        return jnp.round(jnp.concatenate(narrow, axis=1)).astype(jnp.uint8)

    def _refresh(self, data: mjx.Data) -> mjx.Data:
        # mjx.step leaves positions of bodies/cameras from before its last integration.
        data = mjx.kinematics(self.mjx_model, data)
        data = mjx.com_pos(self.mjx_model, data)
        return mjx.camlight(self.mjx_model, data)

    def reset(self, rng: jax.Array, placement: jax.Array) -> State:
        """Initial state for `placement` (rng is accepted for API symmetry; resets are deterministic)."""
        del rng
        placement = jnp.asarray(placement, jnp.float32)
        data = mjx.make_data(self.mjx_model)
        data = self.task.apply_placement(self.mj_model, self.mjx_model, data, placement)
        data = mjx.forward(self.mjx_model, data)
        frame = self.render_frame(data)
        obs = jnp.concatenate([frame] * self.frame_stack, axis=-1)
        return State(data=data, obs=obs, success=self.task.success(self.mjx_model, data, placement),
                     t=jnp.zeros((), jnp.int32), placement=placement)

    def step(self, state: State, action: jax.Array) -> State:
        """Apply one action in [-1, 1]^A (clipped) for `substeps` physics steps, then render."""
        action = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        data = state.data.replace(ctrl=self.task.action_to_ctrl(self.mjx_model, state.data, action))

        def substep(d, _):
            return mjx.step(self.mjx_model, d), None

        data, _ = jax.lax.scan(substep, data, None, length=self.task.substeps)
        data = self._refresh(data)
        frame = self.render_frame(data)
        obs = jnp.concatenate([state.obs[..., 3:], frame], axis=-1) if self.frame_stack > 1 else frame
        return State(data=data, obs=obs, success=self.task.success(self.mjx_model, data, state.placement),
                     t=state.t + 1, placement=state.placement)

    def expert_action(self, state: State) -> jax.Array:
        """Scripted expert's action from privileged state."""
        return self.task.expert_action(self.mjx_model, state.data, state.placement, state.t)

    def dense_reward(self, state: State) -> jax.Array:
        """Privileged shaped reward (diagnostics and the oracle-reward switch only)."""
        return self.task.dense_reward(self.mjx_model, state.data, state.placement)

    def state_features(self, state: State) -> jax.Array:
        """Privileged features [F + 1]: the task's state features and the time t / T.

        A diagnostic stand-in for the encoder's features: phase 2 run on these tells
        whether the RL loop can learn a task when perception is not the limit."""
        t = state.t.astype(jnp.float32) / self.episode_length
        return jnp.concatenate([self.task.state_features(self.mjx_model, state.data, state.placement), t[None]])

    def sample_placements(self, rng: jax.Array, n: int) -> jax.Array:
        """`n` placements uniform over the task's region."""
        return jax.random.uniform(rng, (n, self.placement_low.shape[0]), minval=self.placement_low,
                                  maxval=self.placement_high)

    def validate_placements(self, placements, what: str = "placements") -> np.ndarray:
        return validate_placements(self.task, placements, what=what)

    def rollout(self, policy: Callable[[State], jax.Array], placement, rng=None):
        """Roll `policy(state) -> action` for one episode: (states stacked over T+1, actions [T, A])."""
        state = self.reset(jax.random.PRNGKey(0) if rng is None else rng, placement)

        def body(s, _):
            a = policy(s)
            s2 = self.step(s, a)
            return s2, (s2, a)

        _, (states, actions) = jax.lax.scan(body, state, None, length=self.episode_length)
        states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), state, states)
        return states, actions

    def __repr__(self) -> str:
        return (f"Env({self.name!r}, action_size={self.action_size}, episode_length={self.episode_length}, "
                f"obs={self.obs_shape}{'' if self.render else ', render=False'})")
