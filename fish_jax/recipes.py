"""Recipes: named, complete training configurations, and field-by-field overrides.

A recipe is a function of the task's facts (what the paper also sets per task: its base
policy, seed frames and BC length) that returns a complete `TrainConfig`.  Every other
value lives in the recipe itself, so a configuration has one source of truth; the CLI,
the sweeps, the diagnostics and the benchmarks all start from `make_config`.

- `fish`: the project's default (ARCHITECTURE.md, "Departures from the paper"): a
  keypoint encoder trained by BC with the remaining-motion target and the object term
  (first frames at 32 other placements put a keypoint on the placed object) and the
  equivariance term (keypoints move with a shift of the image), the OT reward on
  relational keypoint features with the Euclidean cost, an open-loop base with the actor
  and critic seeing the rollout's deviation from the replayed demo, persistent
  exploration noise, critic warm-up and delayed actor updates at width 256, learning
  rates 3e-4, one update per online frame.
- `paper`: the paper's and the authors' code's hyperparameters: the dense encoder, z for
  actor, critic and OT, the cosine cost, width 1024, i.i.d. noise std 0.1 clipped at 0.3,
  no critic warm-up or actor delay, the task's own base.  The one concession to the CPU
  is BC's batch (32, the project's; the authors' is up to 256).
"""
from __future__ import annotations

import dataclasses
import types
import typing
from typing import Callable, NamedTuple

from fish_jax.ddpg import DDPGConfig
from fish_jax.train import TrainConfig

__all__ = ["TaskFacts", "RECIPES", "RECIPE_DOCS", "fish", "paper", "make_config", "apply_overrides",
           "override_names", "OverrideError"]


class TaskFacts(NamedTuple):
    """What the paper sets per task and a recipe may read (envs' Task holds them)."""
    base_policy: str = "vinn"
    seed_frames: int = 260
    bc_steps: int = 1000


def fish(task: TaskFacts) -> TrainConfig:
    """The project's FISH recipe (module doc)."""
    return TrainConfig(
        method="fish", base="openloop", reward="ot",
        encoder="keypoints", bc_steps=task.bc_steps, bc_batch=32, bc_pad=4, bc_aux_weight=1.0,
        bc_object_weight=10.0, bc_object_frames=32, bc_equivariance_weight=10.0,
        ot_features="relational", ot_cost="euclidean", agent_features="deviation",
        seed_frames=task.seed_frames, frames_per_update=1,
        ddpg=DDPGConfig(hidden=256, actor_lr=3e-4, critic_lr=3e-4, critic_warmup=100, actor_delay=2,
                        noise_corr=0.9, std=0.3, std_clip=0.6))


def paper(task: TaskFacts) -> TrainConfig:
    """The paper's FISH (module doc)."""
    return TrainConfig(
        method="fish", base=task.base_policy, reward="ot",
        encoder="dense", bc_steps=task.bc_steps, bc_batch=32, bc_pad=4, bc_aux_weight=0.0,
        ot_features="z", ot_cost="cosine", agent_features="z",
        seed_frames=task.seed_frames,
        ddpg=DDPGConfig(hidden=1024, critic_warmup=0, actor_delay=1, noise_corr=0.0, std=0.1, std_clip=0.3))


RECIPES: dict[str, Callable[[TaskFacts], TrainConfig]] = {"fish": fish, "paper": paper}
RECIPE_DOCS = {"fish": "the project's default: keypoints, relational OT, deviation view, open-loop base",
               "paper": "the paper's hyperparameters: dense encoder, z everywhere, cosine OT, width 1024"}


class OverrideError(ValueError):
    """A recipe name or a FIELD=VALUE override that cannot be applied."""


# Value checks beyond the type, per field (dotted name): (test, what it must be).
_POSITIVE = (lambda v: v > 0, "> 0")
_NON_NEGATIVE = (lambda v: v >= 0, ">= 0")
_CHECKS = {
    "frames": _POSITIVE, "parallel_envs": _POSITIVE, "frames_per_update": _POSITIVE, "eval_every": _NON_NEGATIVE,
    "seed_frames": _NON_NEGATIVE, "bc_steps": _NON_NEGATIVE, "bc_batch": _POSITIVE, "knn_k": _POSITIVE,
    "bc_pad": _NON_NEGATIVE, "bc_lr": _POSITIVE, "bc_aux_weight": _NON_NEGATIVE, "reward_scale_target": _POSITIVE,
    "feature_dim": _POSITIVE, "ot_epsilon": _POSITIVE, "bc_object_weight": _NON_NEGATIVE,
    "bc_object_frames": (lambda v: v >= 3, ">= 3"), "bc_equivariance_weight": _NON_NEGATIVE,
    "ddpg.offset_scale": _POSITIVE, "ddpg.actor_lr": _POSITIVE, "ddpg.critic_lr": _POSITIVE,
    "ddpg.tau": (lambda v: 0 < v <= 1, "in (0, 1]"), "ddpg.gamma": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "ddpg.std": _NON_NEGATIVE, "ddpg.std_clip": _NON_NEGATIVE,
    "ddpg.noise_corr": (lambda v: 0 <= v < 1, "in [0, 1)"), "ddpg.critic_warmup": _NON_NEGATIVE,
    "ddpg.actor_delay": _POSITIVE, "ddpg.hidden": _POSITIVE, "ddpg.n_step": _POSITIVE,
    "ddpg.batch_size": _POSITIVE, "ddpg.actor_tile": _POSITIVE, "ddpg.critic_tile": _POSITIVE,
    "ddpg.actor_out_init": _POSITIVE, "ddpg.offset_reg": _NON_NEGATIVE,
    "rot_batch": _POSITIVE, "rot_std": _NON_NEGATIVE, "rot_std_clip": _NON_NEGATIVE, "rot_bc_weight": _NON_NEGATIVE,
    "disc_penalty": _NON_NEGATIVE,
}


def _public_fields(cls):
    return [f for f in dataclasses.fields(cls) if not f.name.startswith("_")]


def override_names() -> list[str]:
    """Every field an override can set, dotted for nested configs (e.g. ddpg.std)."""
    names = []
    for f in _public_fields(TrainConfig):
        if f.name == "ddpg":
            names += [f"ddpg.{g.name}" for g in _public_fields(DDPGConfig)]
        else:
            names.append(f.name)
    return names


def _field_type(cls, name):
    hints = typing.get_type_hints(cls)
    return hints[name]


def _parse(text: str, kind, name: str):
    """text -> a value of type `kind` (int, float, str, bool, tuple, or X | None)."""
    args = typing.get_args(kind)
    if isinstance(kind, types.UnionType) or typing.get_origin(kind) is typing.Union:
        if text.lower() == "none" and type(None) in args:
            return None
        (kind,) = [a for a in args if a is not type(None)]
    origin = typing.get_origin(kind) or kind
    try:
        if origin is bool:
            if text.lower() in ("true", "1", "yes"):
                return True
            if text.lower() in ("false", "0", "no"):
                return False
            raise ValueError
        if origin is int:
            return int(text)
        if origin is float:
            return float(text)
        if origin is tuple:
            parts = [p for p in text.strip("()[] ").split(",") if p.strip()]
            return tuple(int(p) if p.strip().lstrip("-").isdigit() else p.strip() for p in parts)
        if origin is str:
            return text
    except ValueError:
        pass
    expected = {bool: "a bool (true/false)", int: "an int", float: "a float", tuple: "a comma list"}.get(origin, origin)
    raise OverrideError(f"--set {name}={text}: expected {expected}")


def apply_overrides(config: TrainConfig, overrides) -> TrainConfig:
    """`config` with FIELD=VALUE strings applied (dotted for DDPG's fields: ddpg.std=0.1).
    Unknown fields, unparsable values and values out of range raise OverrideError."""
    top, nested = {}, {}
    valid = override_names()
    for item in overrides:
        if "=" not in item:
            raise OverrideError(f"--set {item!r}: expected FIELD=VALUE")
        name, text = (s.strip() for s in item.split("=", 1))
        if name not in valid:
            raise OverrideError(f"--set: unknown field {name!r}; valid fields: {', '.join(valid)}")
        cls, field = (DDPGConfig, name[5:]) if name.startswith("ddpg.") else (TrainConfig, name)
        value = _parse(text, _field_type(cls, field), name)
        test, what = _CHECKS.get(name, (lambda v: True, ""))
        if value is not None and not isinstance(value, (str, tuple)) and not test(value):
            raise OverrideError(f"--set {name}={text}: must be {what}")
        (nested if cls is DDPGConfig else top)[field] = value
    return config.replace(**top, ddpg=config.ddpg.replace(**nested))


def make_config(recipe: str, task: TaskFacts, overrides=()) -> TrainConfig:
    """The named recipe for a task with FIELD=VALUE overrides applied (the one way configs are built)."""
    if recipe not in RECIPES:
        raise OverrideError(f"unknown recipe {recipe!r}; valid recipes: {', '.join(RECIPES)}")
    return apply_overrides(RECIPES[recipe](task), overrides)
