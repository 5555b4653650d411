"""The xArm-like gantry arm that the arm's tasks share: an action in [-1, 1]^A moves the
servos' targets by `step_size` per unit (a scalar, or one per axis); the tool's tip is the
scene's first site; by default the placed object is the scene's first mocap body, set on
the table at the placement's xy (a task with a free object overrides `apply_placement`)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

from envs.core import DeltaTargetTask


def tip_position(data: mjx.Data) -> jax.Array:
    return data.site_xpos[0]


class GantryTask(DeltaTargetTask):
    """The gantry's placement hook (its actions are delta servo targets); a subclass declares
    `step_size` (metres per unit action per step) among its fields."""

    def apply_placement(self, mj_model, mjx_model, data, placement):
        placed = jnp.concatenate([placement, jnp.zeros(1)])
        return data.replace(mocap_pos=data.mocap_pos.at[0].set(placed))
