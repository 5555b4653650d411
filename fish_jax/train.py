"""FISH as one program: `make_train(env_fns, demos, config) -> train(rng)`.

Phase 1 pretrains encoder + BC head on the demos and encodes the demo frames once.
Phase 2 runs rounds, each collect -> relabel -> learn: `collect` rolls out P placements in
parallel for one episode (base action + residual offset + exploration noise), each frame
encoded once by the frozen encoder; `relabel` gives the OT rewards per episode against the
demo features (or the privileged dense reward) and the agent's views of its frames (z or,
with `agent_features`, a view of it read off the demos) for the replay of whole episodes;
`learn` runs the updates that keep one update per `frames_per_update` frames after the
seed frames (schedule="interleaved": `interleaved_round`, the updates inside the episode).
Deterministic evaluation on the fixed placements, all in parallel, every `eval_every` rounds.

fish_jax never imports envs: the environment comes in as `EnvFns`, pure functions.
Diagnostics are adapters over `EnvFns` and `Demos` (experiments/diagnostics): the
perception-free one hands in privileged state features as the observations.  Two hooks
stay here for it: `encoder="identity"` (no phase 1, z = the observation) and `ot_dims`
(the OT reward on some of z's dimensions, the agent and VINN on all of them).
For progress reports and checkpoints the same program is exposed in pieces:
`program.init(rng, bc_params)` and `program.rounds(carry, ctx, n, start)` (a scan over n rounds);
`train(rng)` is init followed by all rounds.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from fish_jax import base as base_lib
from fish_jax import ddpg, rot
from fish_jax.bc import BCPolicy, pretrain_bc
from fish_jax.encoder import HEADS, encoder_feature_dim, random_shift
from fish_jax.encoder_weights import load_encoder_params
from fish_jax.object_location import first_frame_object_keypoints, keypoint_pixel
from fish_jax.ot import COSTS, auto_reward_scale, ot_rewards
from fish_jax.relational import (KeypointRoles, keypoint_roles, relational_features, robot_offsets, robot_offsets_scale,
                                 robot_offsets_spread)
from fish_jax.replay import Replay, replay_add, replay_init, replay_sample

METHODS = ("fish", "openloop", "vinn", "bc", "rot", "rdac", "irl")
# Methods with an online phase: FISH's residual, and ROT's agent (fish_jax.rot) fine-tuning
# the BC policy with the OT reward (rot), a discriminator's (rdac), or from BC's random
# initialisation without the BC term (irl: IRL from scratch).
ONLINE_METHODS = ("fish", "rot", "rdac", "irl")
ROT_METHODS = ("rot", "rdac", "irl")
BASES = ("vinn", "openloop", "bc")  # FISH's base policies
SCHEDULES = ("rounds", "interleaved")
OT_FEATURES = ("z", "relational")
AGENT_FEATURES = ("z", "relational", "deviation")
DEVIATION_SCALES = ("motion", "placements")
GUIDANCE = ("guided", "semi", "unguided")  # the offsets' subspace (the paper's Table 2)
ENCODERS = HEADS + ("identity",)  # "identity": z is the observation itself (no phase 1)
PAPER_FEATURE_DIM = 512  # the width DDPGConfig's action tiles are given for


def make_ot_view(config: "TrainConfig", roles=None) -> Callable:
    """What the OT reward compares, as `config` says: z -> z, z[..., ot_dims], or relational
    keypoint features (`roles`: fish_jax.relational.keypoint_roles); the same view applies
    to rollout and demo features."""
    if config.ot_features == "relational":
        if roles is None:
            raise ConfigError("ot_features='relational' needs keypoint roles")
        return lambda z: relational_features(z, roles)
    if config.ot_dims is not None:
        idx = np.asarray(config.ot_dims)
        return lambda z: z[..., idx]
    return lambda z: z


def reads_roles(config: "TrainConfig") -> bool:
    """Whether `config`'s OT reward or agent view reads keypoint roles (fish_jax.relational)."""
    return config.ot_features == "relational" or config.agent_features in ("relational", "deviation")


def roles_for(config: "TrainConfig", demo_feats, first_feats, demo_pixels=None, first_frames=None
              ) -> KeypointRoles | None:
    """The keypoint roles `config`'s OT reward or agent view reads (fish_jax.relational,
    from demo features [N, T+1, D] and first frames at other placements [E, D]), else None.
    With BC's object term (`bc_object_weight` > 0) the object weights come from where the
    first frames' pixels show the object: the demos' `demo_pixels` [N, T+1, H, W, C] and
    the others' `first_frames` [E, H, W, C] (fish_jax.object_location)."""
    if not reads_roles(config):
        return None
    if config.bc_object_weight > 0:
        if demo_pixels is None or first_frames is None:
            raise ValueError("roles with BC's object term need the demos' pixels and the first frames")
        frames = jnp.concatenate([demo_pixels[:, 0], first_frames])
        return keypoint_roles(demo_feats, first_feats, object_at=first_frame_object_keypoints(frames),
                              object_sigma=keypoint_pixel(frames.shape[-2]))
    return keypoint_roles(demo_feats, first_feats)


def round_keys(rng):
    """A round's keys (next carry key, placements, rollout, updates): the round functions
    and the first round's placements read in `init` split them alike."""
    return jax.random.split(rng, 4)


def with_demo_deviation(view, demo_views, demo_idx, t, scale=1.0):
    """view [..., F] -> [..., 2F]: the view beside its deviation from demo `demo_idx`'s view at
    step `t`, divided by `scale` (demo_views [N, T+1, F]; demo_idx and t integer arrays
    broadcast against view's leading axes).  With the open-loop base, which replays that
    demo, the deviation is what the residual must undo: zero while the rollout looks like
    the demo at the same step."""
    return jnp.concatenate([view, (view - demo_views[demo_idx, t]) / scale], -1)


def scale_action_tiles(ddpg_config: ddpg.DDPGConfig, agent_dim: int) -> ddpg.DDPGConfig:
    """The DDPG config with a_b's and a_r's tile counts scaled by agent_dim / 512.

    The paper tiles the actions so they are not drowned by 512-d features; this keeps
    that ratio for other widths (8-d state features under tile 100 drown the features)."""
    width = agent_dim / PAPER_FEATURE_DIM
    return ddpg_config.replace(actor_tile=max(1, round(ddpg_config.actor_tile * width)),
                               critic_tile=max(1, round(ddpg_config.critic_tile * width)))


class ConfigError(ValueError):
    """A TrainConfig that `make_train` cannot build a program from."""


class EnvFns(NamedTuple):
    """What FISH needs from an environment, as pure functions and static facts."""
    reset: Callable  # (rng, placement) -> state
    step: Callable  # (state, action) -> state
    obs: Callable  # state -> uint8 pixels [H, W, C] (float features [F] with encoder="identity")
    success: Callable  # state -> bool
    dense_reward: Callable  # state -> float (privileged; oracle reward and diagnostics)
    sample_placements: Callable  # (rng, n) -> [n, P]
    eval_placements: Any  # [E, P]
    episode_length: int
    action_size: int
    guide_mask: Any  # [A]
    semi_guide_mask: Any = None  # [A], the semi-guided subspace (None: the guided axes at full weight)


class Demos(NamedTuple):
    pixels: jax.Array  # uint8 [N, T+1, H, W, C] (float features [N, T+1, F] with encoder="identity")
    actions: jax.Array  # [N, T, A]


@struct.dataclass
class TrainConfig:
    method: str = struct.field(pytree_node=False, default="fish")
    base: str = struct.field(pytree_node=False, default="vinn")  # FISH's base: vinn | openloop | bc
    reward: str = struct.field(pytree_node=False, default="ot")  # ot | oracle
    ot_cost: str = struct.field(pytree_node=False, default="cosine")  # fish_jax.ot.COSTS
    ot_epsilon: float = struct.field(pytree_node=False, default=0.01)  # Sinkhorn's, absolute (the paper's)
    # Indices of z the OT reward compares (None: all of z).  A diagnostic's hook: with the
    # state diagnostic's identity encoder it picks privileged features, e.g. peg-in-cup's
    # relative ones (ARCHITECTURE.md); an adapter cannot, as the agent and VINN see all of z.
    ot_dims: tuple | None = struct.field(pytree_node=False, default=None)
    # "z", or "relational": the keypoint encoder's robot keypoints relative to the placed
    # object, roles read off the demos (fish_jax.relational).
    ot_features: str = struct.field(pytree_node=False, default="z")
    # What the actor and critic see: z (the paper's), or "relational" (keypoint encoder):
    # the robot keypoints' offsets from the placed object's, at unit RMS over the demo
    # frames (fish_jax.relational.robot_offsets / robot_offsets_scale; roles read off the demos).
    agent_features: str = struct.field(pytree_node=False, default="z")
    # With agent_features="deviation", what the deviation is divided by: "motion" (the
    # view's own unit, the demo motion's RMS) or "placements" (the spread that the
    # placement alone gives the first frames' views, so that a task whose object moves by
    # millimetres gets unit-scale deviations too; fish_jax.relational.robot_offsets_spread).
    deviation_scale: str = struct.field(pytree_node=False, default="motion")
    # The subspace the offsets live in (GUIDANCE): the task's guided mask, its semi-guided
    # one, or every action axis (unguided; fish_jax.train.offset_mask).
    guidance: str = struct.field(pytree_node=False, default="guided")
    frames: int = struct.field(pytree_node=False, default=2000)
    parallel_envs: int = struct.field(pytree_node=False, default=10)
    seed_frames: int = struct.field(pytree_node=False, default=260)
    frames_per_update: int = struct.field(pytree_node=False, default=2)
    # "rounds": a round's updates run after its P episodes; "interleaved": during the
    # episodes, after every env step that completes `frames_per_update` frames (with
    # P = 1 this is the authors' schedule: an update every 2 steps inside the episode).
    schedule: str = struct.field(pytree_node=False, default="rounds")
    eval_every: int = struct.field(pytree_node=False, default=1)  # rounds; 0: only the final evaluation
    bc_steps: int = struct.field(pytree_node=False, default=1000)
    bc_batch: int = struct.field(pytree_node=False, default=32)  # the CLI default too
    knn_k: int = struct.field(pytree_node=False, default=5)
    feature_dim: int = struct.field(pytree_node=False, default=512)  # dense head; keypoints: 2 x 32 filters
    # The BC encoder's head: dense | keypoints; or "identity": the env's `obs` are features
    # already, used as z as they are (the state diagnostic's adapter; no phase 1, no BC).
    encoder: str = struct.field(pytree_node=False, default="dense")
    bc_pad: int = struct.field(pytree_node=False, default=4)  # random-shift augmentation, pixels
    bc_lr: float = 1e-4
    # Weight of BC's auxiliary remaining-motion target (fish_jax.bc; 0 = the paper's BC).
    bc_aux_weight: float = struct.field(pytree_node=False, default=0.0)
    # Weight of BC's object-location target (fish_jax.bc, keypoint encoder; 0 = none) and
    # how many placements' first frames (reset, no action) it reads, beside the demos'.
    bc_object_weight: float = struct.field(pytree_node=False, default=0.0)
    bc_object_frames: int = struct.field(pytree_node=False, default=32)
    # BC's equivariance term (keypoint encoder; fish_jax.bc): the keypoints asked to move
    # with a shift of the image, at this weight.
    bc_equivariance_weight: float = struct.field(pytree_node=False, default=0.0)
    # A .npz of user-supplied encoder weights (fish_jax.encoder_weights) in place of BC's
    # encoder, frozen in phase 1 (the paper's pretrained encoders; None: BC trains its own).
    encoder_weights: str | None = struct.field(pytree_node=False, default=None)
    reward_scale_target: float = 10.0
    ddpg: ddpg.DDPGConfig = ddpg.DDPGConfig()
    # ROT's agent (methods rot, rdac, irl; fish_jax.rot), beside the DDPG settings above:
    # its batch (docs/rot.md: the encoder's backward sets the cost), exploration noise on
    # the full action, the BC term's weight (ROT's alpha) and RDAC's gradient penalty.
    rot_batch: int = struct.field(pytree_node=False, default=64)
    rot_std: float = 0.1
    rot_std_clip: float = 0.3
    rot_bc_weight: float = 0.03
    disc_penalty: float = 10.0
    # FISH with the residual's own copy of the BC encoder trained through the critic's loss
    # (the paper's "encoder not fixed"); the base and the OT reward keep the frozen encoder.
    # Its updates re-encode `finetune_batch` replay frames (the encoder's backward sets the cost).
    finetune_encoder: bool = struct.field(pytree_node=False, default=False)
    finetune_batch: int = struct.field(pytree_node=False, default=64)

    @property
    def rounds(self) -> int:
        # `frames` is a budget: whole rounds within it (key insertion's 150-frame rounds: 13 of 2000)
        return self.frames // self.episode_frames if self.method in ONLINE_METHODS else 0

    @property
    def episode_frames(self) -> int:
        return self._episode_length * self.parallel_envs

    _episode_length: int = struct.field(pytree_node=False, default=20)

    def for_env(self, env_fns: EnvFns) -> "TrainConfig":
        return self.replace(_episode_length=int(env_fns.episode_length))


class Carry(NamedTuple):
    rng: jax.Array
    agent: ddpg.AgentState | rot.RotAgent
    replay: Replay
    reward_scale: jax.Array
    frames: jax.Array
    updates: jax.Array
    round: jax.Array


@struct.dataclass
class Context:
    """What phase 1 leaves phase 2: the BC parameters, the demos' features and VINN's keys and
    values; with keypoint roles (fish_jax.relational), what the OT reward and agent views read."""
    bc: Any  # BC parameters ({} with encoder="identity")
    demo_feats: jax.Array  # [N, T+1, D]
    keys: jax.Array  # VINN's
    values: jax.Array
    roles: KeypointRoles | None = None  # ot_features="relational" or agent_features != "z"
    offsets_scale: jax.Array | None = None  # agent_features != "z": the robot offsets' RMS over the demos
    demo_agent_views: jax.Array | None = None  # agent_features="deviation": [N, T+1, D]
    deviation_scale: jax.Array | float = 1.0  # agent_features="deviation": what the deviation is divided by


class Program(NamedTuple):
    pretrain: Callable  # (rng, progress=None) -> (bc_params, bc_losses); progress(step): bc.pretrain_bc
    init: Callable  # (rng, bc_params) -> (carry, context)
    rounds: Callable  # (carry, context, n, start=0) -> (carry, metrics stacked over n rounds)
    evaluate: Callable  # (context, acting_params(agent) | None, placements, with_frames=False) -> dict
    train: Callable  # rng -> (final carry, metrics)
    # (context, acting_params(agent) | None, placements, rng | None, with_frames=False) -> episode dict
    # (z, a_b, a_r, dense, success, ...); rng None: deterministic, else exploration noise
    rollout: Callable
    rewards: Callable  # (context, episode dict) -> per-step rewards [P, T] (OT or oracle, unscaled)


def offset_mask(guidance: str, env_fns: EnvFns) -> np.ndarray:
    """The residual's mask [A] for `guidance` (GUIDANCE): the task's guided mask, its
    semi-guided one (default: the guided axes at full weight), or all ones (unguided)."""
    guided = np.asarray(env_fns.guide_mask, np.float32)
    if guidance == "guided":
        return guided
    if guidance == "semi":
        semi = env_fns.semi_guide_mask
        return (guided > 0).astype(np.float32) if semi is None else np.asarray(semi, np.float32)
    if guidance == "unguided":
        return np.ones_like(guided)
    raise ConfigError(f"unknown guidance {guidance!r}; valid: {', '.join(GUIDANCE)}")


def acting_params(agent):
    """What `Program.rollout` and `evaluate` act with for a phase-2 agent: its actor's
    parameters, with the fine-tuned encoder's beside them (finetune_encoder)."""
    encoder = getattr(agent, "encoder", None)
    return agent.actor if encoder is None else {"actor": agent.actor, "encoder": encoder}


def base_kind_of(config: TrainConfig) -> str:
    """The base policy a config runs: FISH's `base`, the frozen BC policy for ROT's agent
    (the soft Q-filter's reference), or the method itself."""
    if config.method in ROT_METHODS:
        return "bc"
    return config.base if config.method == "fish" else config.method


def method_overrides(method: str) -> list[str]:
    """FIELD=VALUE settings a method implies, applied before the user's: IRL from scratch
    starts from BC's random initialisation (no BC steps) and has no BC term."""
    return ["bc_steps=0", "rot_bc_weight=0"] if method == "irl" else []


def bc_policy(config: TrainConfig, action_dim: int) -> BCPolicy:
    """The BC model (encoder and heads) that `config`'s phase 1 trains; every reader of
    the cached BC parameters builds it here, so the two cannot drift apart."""
    return BCPolicy(action_dim=action_dim, feature_dim=config.feature_dim, encoder_head=config.encoder,
                    remaining_head=config.bc_aux_weight > 0)


def make_train(env_fns: EnvFns, demos: Demos, config: TrainConfig) -> Program:
    if config.method not in METHODS:
        raise ConfigError(f"unknown method {config.method!r}; valid: {', '.join(METHODS)}")
    if config.base not in BASES:
        raise ConfigError(f"unknown base policy {config.base!r}; valid: {', '.join(BASES)}")
    if config.reward not in ("ot", "oracle"):
        raise ConfigError(f"unknown reward {config.reward!r}; valid: ot, oracle")
    if config.ot_cost not in COSTS:
        raise ConfigError(f"unknown OT cost {config.ot_cost!r}; valid: {', '.join(COSTS)}")
    if config.schedule not in SCHEDULES:
        raise ConfigError(f"unknown schedule {config.schedule!r}; valid: {', '.join(SCHEDULES)}")
    round_frames = config.parallel_envs * int(env_fns.episode_length)
    rot_agent = config.method in ROT_METHODS
    if config.method in ONLINE_METHODS and config.frames < round_frames:
        raise ConfigError(f"frames={config.frames} is less than one round's frames ({config.parallel_envs} x "
                          f"{env_fns.episode_length} = {round_frames}): the online phase runs whole rounds within frames")
    if rot_agent and config.schedule != "rounds":
        raise ConfigError(f"method {config.method!r} runs the rounds schedule only, got schedule={config.schedule!r}")
    if config.method == "irl" and config.bc_steps != 0:
        raise ConfigError(f"irl (IRL from scratch) starts from BC's random initialisation: bc_steps must be 0, "
                          f"got {config.bc_steps}")
    if config.schedule == "interleaved" and config.method == "fish" and config.seed_frames < round_frames:
        raise ConfigError(f"the interleaved schedule needs seed_frames >= one round's frames "
                          f"({config.parallel_envs} x {env_fns.episode_length} = {round_frames}, got "
                          f"{config.seed_frames}): the reward scale is set from the first round's returns")
    finetune = config.finetune_encoder
    if finetune and (config.method != "fish" or config.schedule != "rounds" or config.encoder == "identity"):
        raise ConfigError("finetune_encoder is FISH's (method fish) with a BC encoder (not 'identity') and the rounds "
                          f"schedule; got method={config.method!r}, encoder={config.encoder!r}, "
                          f"schedule={config.schedule!r}")
    reads_frames = rot_agent or finetune  # the agent reads frames: its replay keeps them
    identity = config.encoder == "identity"
    if identity:
        if "bc" in (config.method, config.base) or rot_agent:
            raise ConfigError("encoder='identity' has no BC encoder or head: use FISH with a vinn or openloop base")
        config = config.replace(feature_dim=int(demos.pixels.shape[-1]))
    elif config.encoder not in HEADS:
        raise ConfigError(f"unknown encoder head {config.encoder!r}; valid: {', '.join(ENCODERS)}")
    else:
        config = config.replace(feature_dim=encoder_feature_dim(config.encoder, config.feature_dim))
    if config.ot_dims is not None and (not config.ot_dims or not all(
            isinstance(i, int) and 0 <= i < config.feature_dim for i in config.ot_dims)):
        raise ConfigError(f"ot_dims must be a non-empty tuple of feature indices in [0, {config.feature_dim}), "
                          f"got {config.ot_dims!r}")
    if config.ot_features not in OT_FEATURES:
        raise ConfigError(f"unknown OT features {config.ot_features!r}; valid: {', '.join(OT_FEATURES)}")
    if config.ot_features == "relational" and (config.encoder != "keypoints" or config.ot_dims is not None):
        raise ConfigError("ot_features='relational' needs the keypoint encoder (encoder='keypoints') and no ot_dims")
    if config.agent_features not in AGENT_FEATURES:
        raise ConfigError(f"unknown agent features {config.agent_features!r}; valid: {', '.join(AGENT_FEATURES)}")
    if config.deviation_scale not in DEVIATION_SCALES:
        raise ConfigError(f"unknown deviation scale {config.deviation_scale!r}; valid: {', '.join(DEVIATION_SCALES)}")
    if config.agent_features != "z" and config.encoder != "keypoints":
        raise ConfigError(f"agent_features={config.agent_features!r} needs the keypoint encoder")
    if config.bc_equivariance_weight > 0 and config.encoder != "keypoints":
        raise ConfigError(f"BC's equivariance term (bc_equivariance_weight > 0) needs the keypoint encoder, "
                          f"got {config.encoder!r}")
    if config.bc_object_weight > 0:
        if config.encoder != "keypoints":
            raise ConfigError(f"BC's object term (bc_object_weight > 0) needs the keypoint encoder, got {config.encoder!r}")
        n_first = int(demos.actions.shape[0]) + config.parallel_envs
        if reads_roles(config) and n_first < 3:
            raise ConfigError(f"BC's object term reads the object off first frames at 3 or more placements: the demos' "
                              f"and the first round's {config.parallel_envs} episodes give {n_first}; raise parallel_envs")
    agent_dim = config.feature_dim * (2 if config.agent_features == "deviation" else 1)
    config = config.for_env(env_fns).replace(ddpg=scale_action_tiles(config.ddpg, agent_dim))
    T, A, P = int(env_fns.episode_length), int(env_fns.action_size), config.parallel_envs
    mask = jnp.ones(A) if rot_agent else jnp.asarray(offset_mask(config.guidance, env_fns))
    eval_placements = jnp.asarray(env_fns.eval_placements, jnp.float32)
    demo_pixels, demo_actions = jnp.asarray(demos.pixels), jnp.asarray(demos.actions, jnp.float32)
    model = bc_policy(config, A)
    dcfg = config.ddpg
    base_kind = base_kind_of(config)
    updates_per_round = config.episode_frames // config.frames_per_update
    capacity = max(config.rounds, 1) * P
    rdac = config.method == "rdac"
    rcfg = rot.RotConfig(
        ddpg=scale_action_tiles(config.ddpg, config.feature_dim).replace(batch_size=config.rot_batch),
        std=config.rot_std, std_clip=config.rot_std_clip, bc_weight=config.rot_bc_weight, pad=config.bc_pad,
        discriminator=rdac, disc_penalty=config.disc_penalty)
    demo_obs_flat = demo_pixels[:, :T].reshape((-1,) + demo_pixels.shape[2:])  # ROT's BC term's pairs
    demo_actions_flat = demo_actions.reshape(-1, A)

    def first_frames(placements):
        """Episodes' first frames at `placements` (reset, before any action)."""
        return jax.vmap(lambda p: env_fns.obs(env_fns.reset(jax.random.PRNGKey(0), p)))(placements)

    def object_frames(rng):
        """The demos' first frames and `bc_object_frames` more at sampled placements: what
        BC's object term reads."""
        placements = env_fns.sample_placements(jax.random.fold_in(rng, 2), config.bc_object_frames)
        return jnp.concatenate([demo_pixels[:, 0], first_frames(placements)])

    encoder_params = None
    if config.encoder_weights is not None:
        if identity:
            raise ConfigError("encoder_weights replaces BC's encoder: it has no meaning with encoder='identity'")
        like = jax.eval_shape(lambda: model.init(jax.random.PRNGKey(0), demo_pixels[0, :1],
                                                 method=BCPolicy.all_heads))["params"]["encoder"]
        try:
            encoder_params = load_encoder_params(config.encoder_weights, like)
        except ValueError as e:
            raise ConfigError(str(e)) from None

    def pretrain(rng, progress=None):
        if identity:
            return {}, jnp.zeros((0,))
        frames = object_frames(rng) if config.bc_object_weight > 0 else None
        return pretrain_bc(rng, model, demo_pixels, demo_actions, steps=config.bc_steps,
                           batch_size=config.bc_batch, lr=config.bc_lr, pad=config.bc_pad,
                           aux_weight=config.bc_aux_weight, object_frames=frames,
                           object_weight=config.bc_object_weight, progress=progress,
                           encoder_params=encoder_params, equivariance_weight=config.bc_equivariance_weight)

    def encode(bc_params, pixels):
        if identity:
            return pixels.astype(jnp.float32)
        lead = pixels.shape[:-3]
        z = model.apply(bc_params, pixels.reshape((-1,) + pixels.shape[-3:]), method=BCPolicy.encode)
        return z.reshape(lead + (z.shape[-1],))

    def first_round_frames(k_run):
        """The first online round's first frames: with the demos' they show what the
        placement moves."""
        return first_frames(env_fns.sample_placements(round_keys(k_run)[1], P))

    def make_context(bc_params, k_run):
        demo_feats = encode(bc_params, demo_pixels)  # [N, T+1, D]
        keys, values = base_lib.demo_keys_values(demo_feats, demo_actions)
        frames = first_round_frames(k_run)
        first_feats = encode(bc_params, frames)
        roles = roles_for(config, demo_feats, first_feats, demo_pixels, frames)  # once, not per step
        offsets_scale = demo_agent_views = None
        deviation_scale = jnp.ones(())
        if config.agent_features in ("relational", "deviation"):
            offsets_scale = robot_offsets_scale(demo_feats, roles)
            if config.agent_features == "deviation":
                demo_agent_views = robot_offsets(demo_feats, roles) / offsets_scale
                if config.deviation_scale == "placements":
                    deviation_scale = robot_offsets_spread(first_feats, roles) / offsets_scale
        return Context(bc_params, demo_feats, keys, values, roles, offsets_scale, demo_agent_views, deviation_scale)

    def agent_view(ctx, z, t, demo_idx):
        """What the actor and critic see: z or its relational view (with "deviation", beside its
        deviation from demo `demo_idx`'s at step t; t and demo_idx broadcast against z's leading axes)."""
        if config.agent_features == "z":
            return z
        view = robot_offsets(z, ctx.roles) / ctx.offsets_scale
        if config.agent_features == "deviation":
            return with_demo_deviation(view, ctx.demo_agent_views, demo_idx, t, ctx.deviation_scale)
        return view

    def base_action(ctx, z, t, demo_idx):
        if base_kind == "vinn":
            return base_lib.knn_lwr(z, ctx.keys, ctx.values, config.knn_k)
        if base_kind == "openloop":
            return base_lib.openloop_action(demo_actions[demo_idx], t)
        return model.apply(ctx.bc, z, method=BCPolicy.act_from_features)

    bases = jax.vmap(base_action, in_axes=(None, 0, None, 0))

    # An episode in three pieces, so that the interleaved round can update between env steps.
    def episode_start(ctx, placements, rng):
        """-> the env step's carry (env states, z, key, AR(1) noise, the frames ROT's actor reads
        or None) and each episode's nearest demo."""
        states = jax.vmap(env_fns.reset, in_axes=(None, 0))(jax.random.PRNGKey(0), placements)
        frames0 = jax.vmap(env_fns.obs)(states)
        z0 = encode(ctx.bc, frames0)
        demo_idx = jax.vmap(lambda z: base_lib.nearest_demo(z, ctx.demo_feats))(z0)
        key = jax.random.PRNGKey(0) if rng is None else rng
        # the noise's start (unused by the deterministic policy, rng=None)
        n = placements.shape[0]
        eps0 = jnp.zeros((n, A)) if rng is None else jax.random.normal(jax.random.fold_in(key, T), (n, A))
        return (states, z0, key, eps0, frames0 if reads_frames else None), demo_idx

    def env_step(ctx, demo_idx, actor_params, explore, keep_frames, carry, t):
        """Act at step t (base action + residual, with exploration noise if `explore`; the base alone
        if actor_params is None; ROT's agent: its action, a_r, from the frames; the fine-tuned
        encoder's residual: from the frames through it) and step the envs
        -> (carry, (z, a_b, a_r, dense, frames | None))."""
        states, z, key, eps, frame = carry
        key, k = jax.random.split(key)
        a_b = bases(ctx, z, t, demo_idx)
        if explore:
            eps = ddpg.correlated_noise(k, eps, 0.0 if rot_agent else dcfg.noise_corr)
        if actor_params is None:  # ROT's a_r is the executed action
            a_r, a = (a_b if rot_agent else jnp.zeros_like(a_b)), a_b
        elif rot_agent:
            a = a_r = rot.act(rcfg, model, actor_params, frame, eps if explore else None)
        elif finetune:
            z_own = rot.encode(model, actor_params["encoder"], frame)
            a_r, a = ddpg.act(dcfg, actor_params["actor"], agent_view(ctx, z_own, t, demo_idx), a_b, mask,
                              eps=eps if explore else None)
        else:
            a_r, a = ddpg.act(dcfg, actor_params, agent_view(ctx, z, t, demo_idx), a_b, mask,
                              eps=eps if explore else None)
        states = jax.vmap(env_fns.step)(states, a)
        frames = jax.vmap(env_fns.obs)(states)
        z_next = encode(ctx.bc, frames)
        dense = jax.vmap(env_fns.dense_reward)(states)
        return ((states, z_next, key, eps, frames if reads_frames else None),
                (z, a_b, a_r, dense, frames if keep_frames else None))

    def episode_end(ctx, demo_idx, carry, steps, frames0=None):
        """The scanned steps [T, P, ...] -> the episode dict (per episode, z and a_b with the last frame's)."""
        states, z_last = carry[0], carry[1]
        zs, a_bs, a_rs, dense, frames = steps
        a_b_last = bases(ctx, z_last, jnp.asarray(T), demo_idx)
        tr = lambda x: jnp.swapaxes(x, 0, 1)
        with_last = lambda xs, last: jnp.concatenate([tr(xs), last[:, None]], 1)
        ep = {"z": with_last(zs, z_last), "a_b": with_last(a_bs, a_b_last), "a_r": tr(a_rs), "dense": tr(dense),
              "success": jax.vmap(env_fns.success)(states).astype(jnp.float32), "final_state": states,
              "demo_idx": demo_idx}
        return ep if frames0 is None else {**ep, "frames": jnp.concatenate([frames0[:, None], tr(frames)], 1)}

    def rollout(ctx, actor_params, placements, rng, with_frames=False):
        """P episodes in parallel -> dict of z [P,T+1,D], a_b [P,T+1,A], a_r [P,T,A], dense [P,T],
        success [P], final_state (env states), demo_idx [P] (and frames [P,T+1,...])."""
        carry, demo_idx = episode_start(ctx, placements, rng)
        frames0 = jax.vmap(env_fns.obs)(carry[0]) if with_frames else None  # the same as ROT's carry's
        carry, steps = jax.lax.scan(
            lambda c, t: env_step(ctx, demo_idx, actor_params, rng is not None, with_frames, c, t),
            carry, jnp.arange(T))
        return episode_end(ctx, demo_idx, carry, steps, frames0)

    def episode_rewards(ctx, ep):
        if config.reward == "oracle":
            return ep["dense"]
        view = make_ot_view(config, ctx.roles)
        demo_view = view(ctx.demo_feats)
        reward = lambda z: ot_rewards(view(z), demo_view, cost=config.ot_cost, epsilon=config.ot_epsilon)
        frame_rewards, _ = jax.vmap(reward)(ep["z"])
        return frame_rewards[:, 1:]  # the action at o_t is credited with o_{t+1}'s reward

    def offsets(ep):
        """The episodes' offsets [P, T, A]: FISH's masked residuals; for ROT's agent, its
        actions' departures from the frozen BC policy's."""
        return ep["a_r"] - ep["a_b"][:, :-1] if rot_agent else ep["a_r"] * mask

    def evaluate(ctx, actor_params, placements, with_frames=False):
        ep = rollout(ctx, actor_params, placements, None, with_frames)
        out = {"success": ep["success"], "final_dense": ep["dense"][:, -1],
               "mean_abs_offset": jnp.mean(jnp.abs(offsets(ep)))}
        return {**out, "frames": ep["frames"]} if with_frames else out

    def init(rng, bc_params):
        k_agent, k_run = jax.random.split(rng)
        ctx = make_context(bc_params, k_run)
        if rot_agent:  # the replay keeps the frames (the encoder trains) and the frozen z (RDAC's input)
            agent = rot.agent_init(k_agent, rcfg, model, bc_params, config.feature_dim, config.feature_dim)
            replay = replay_init(capacity, T, config.feature_dim, A, frame_shape=demo_pixels.shape[-3:])
        else:  # the fine-tuned encoder starts as BC's; its replay keeps the frames
            own = bc_params["params"]["encoder"] if finetune else None
            agent = ddpg.agent_init(k_agent, dcfg, agent_dim, A, encoder=own)
            replay = replay_init(capacity, T, agent_dim, A, frame_shape=demo_pixels.shape[-3:] if finetune else None)
        carry = Carry(k_run, agent, replay,
                      jnp.zeros(()), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32),
                      jnp.zeros((), jnp.int32))
        return carry, ctx

    def updates_allowed(r):
        """Updates in round r: one per `frames_per_update` frames after the seed frames."""
        target = lambda frames: jnp.maximum((frames - config.seed_frames) // config.frames_per_update, 0)
        return jnp.clip(target((r + 1) * P * T) - target(r * P * T), 0, updates_per_round)

    def gated_update(ctx, agent, slot, allowed, replay, scale, keys):
        """Update slot `slot` of a round -> (agent, critic loss | NaN).  Slots run in order; the first
        `updates_per_round - allowed` are the ones that fall before the seed frames."""
        def do(a):
            ka, kb = jax.random.split(keys[slot])
            if rot_agent:
                batch = replay_sample(replay, ka, rcfg.ddpg.batch_size, dcfg.n_step, dcfg.gamma, scale)
                k_demo, kb = jax.random.split(kb)
                i = jax.random.randint(k_demo, (rcfg.ddpg.batch_size,), 0, demo_obs_flat.shape[0])
                demo_z = ctx.demo_feats[:, :T].reshape(-1, ctx.demo_feats.shape[-1])[i] if rdac else None
                a2, m = rot.update(rcfg, model, a, batch, demo_obs_flat[i], demo_actions_flat[i], kb, demo_z)
            elif finetune:
                batch = replay_sample(replay, ka, config.finetune_batch, dcfg.n_step, dcfg.gamma, scale)

                def features(enc, nxt, k):  # the agent's view of the batch's frames through `enc`
                    frames, t = (batch.next_obs, batch.next_t) if nxt else (batch.obs, batch.t)
                    z = rot.encode(model, enc, random_shift(k, frames, config.bc_pad))
                    return agent_view(ctx, z, t, batch.demo_idx)

                a2, m = ddpg.update(dcfg, a, batch, mask, kb, features)
            else:
                batch = replay_sample(replay, ka, dcfg.batch_size, dcfg.n_step, dcfg.gamma, scale)
                a2, m = ddpg.update(dcfg, a, batch, mask, kb)
            return a2, m["critic_loss"]

        return jax.lax.cond(slot >= updates_per_round - allowed, do, lambda a: (a, jnp.nan), agent)

    # -- phase 2: a round is collect -> relabel -> learn ------------------------------------
    def collect(ctx, agent, placements, rng):
        """P episodes in parallel with the agent's exploring actor -> the episode dict (with the
        frames for an agent that reads them: its replay keeps them)."""
        return rollout(ctx, acting_params(agent), placements, rng, with_frames=reads_frames)

    def relabel(ctx, ep, c: Carry):
        """-> the episode's rewards [P, T] (OT or oracle, unscaled; RDAC: the discriminator's), the
        reward scale (set from round 0's returns; RDAC: 1) and the agent's views of its frames
        [P, T+1, F] for the replay (ROT's agent: the frozen encoder's z, the discriminator's input)."""
        if rdac:  # the discriminator's logit on the frozen features of o_{t+1}, unscaled (scale 1)
            rewards = rot.discriminator_reward(c.agent.disc, rcfg, ep["z"][:, 1:])
            return rewards, jnp.ones(()), ep["z"]
        rewards = episode_rewards(ctx, ep)
        scale = jnp.where(c.round == 0, auto_reward_scale(rewards.sum(-1), config.reward_scale_target),
                          c.reward_scale)
        if rot_agent:
            return rewards, scale, ep["z"]
        views = agent_view(ctx, ep["z"], jnp.arange(T + 1)[None], ep["demo_idx"][:, None])
        return rewards, scale, views

    def learn(ctx, agent, replay, scale, round_index, keys):
        """Round `round_index`'s gated DDPG updates -> (agent, critic losses [updates_per_round])."""
        allowed = updates_allowed(round_index)
        return jax.lax.scan(lambda a, slot: gated_update(ctx, a, slot, allowed, replay, scale, keys), agent,
                            jnp.arange(updates_per_round))

    def one_round(ctx, c: Carry, r):
        rng, k_place, k_roll, k_upd = round_keys(c.rng)
        placements = env_fns.sample_placements(k_place, P)
        ep = collect(ctx, c.agent, placements, k_roll)
        rewards, scale, views = relabel(ctx, ep, c)
        replay = replay_add(c.replay, views, ep["a_b"], ep["a_r"], rewards, ep.get("frames") if reads_frames else None,
                            ep["demo_idx"] if finetune else None)
        agent, losses = learn(ctx, c.agent, replay, scale, r, jax.random.split(k_upd, updates_per_round))
        return end_round(ctx, c, r, rng, ep, rewards, scale, replay, agent, losses)

    def interleaved_round(ctx, c: Carry, r):
        """The interleaved schedule: the update slots due once an env step's P frames are in run
        right after it, sampling the replay as the round found it, and the latest actor acts."""
        rng, k_place, k_roll, k_upd = round_keys(c.rng)
        placements = env_fns.sample_placements(k_place, P)
        keys = jax.random.split(k_upd, updates_per_round)
        allowed = updates_allowed(r)
        per_step = -(-P // config.frames_per_update)

        def updates_due(agent, losses, t):
            # slots [first, last): floor((t+1) P / fpu) in all once step t is done
            first, last = (t * P) // config.frames_per_update, ((t + 1) * P) // config.frames_per_update

            def one(lr, j):
                agent, losses = lr
                slot = first + j

                def run(a):
                    a, loss = gated_update(ctx, a, slot, allowed, c.replay, c.reward_scale, keys)
                    return a, losses.at[slot].set(loss)

                return jax.lax.cond(slot < last, run, lambda a: (a, losses), agent), None

            return jax.lax.scan(one, (agent, losses), jnp.arange(per_step))[0]

        env_carry, demo_idx = episode_start(ctx, placements, k_roll)

        def step(carry, t):
            env_carry, agent, losses = carry
            env_carry, out = env_step(ctx, demo_idx, acting_params(agent), True, False, env_carry, t)
            agent, losses = updates_due(agent, losses, t)
            return (env_carry, agent, losses), out

        (env_carry, agent, losses), steps = jax.lax.scan(
            step, (env_carry, c.agent, jnp.full(updates_per_round, jnp.nan)), jnp.arange(T))
        ep = episode_end(ctx, demo_idx, env_carry, steps)
        rewards, scale, views = relabel(ctx, ep, c)
        replay = replay_add(c.replay, views, ep["a_b"], ep["a_r"], rewards)
        return end_round(ctx, c, r, rng, ep, rewards, scale, replay, agent, losses)

    def end_round(ctx, c: Carry, r, rng, ep, rewards, scale, replay, agent, losses):
        """The evaluation every `eval_every` rounds, the round's metrics and the next carry."""
        returns = rewards.sum(-1)
        frames = c.frames + P * T
        updates = c.updates + updates_allowed(r)
        skipped = lambda: jax.tree.map(lambda x: jnp.full_like(x, jnp.nan),
                                       jax.eval_shape(evaluate, ctx, acting_params(agent), eval_placements))
        ev = skipped() if config.eval_every == 0 else jax.lax.cond(  # 0: no evaluation in the rounds' program
            (r + 1) % config.eval_every == 0, lambda: evaluate(ctx, acting_params(agent), eval_placements), skipped)
        metrics = {"frames": frames,
                   "updates": updates, "episode_return": returns.mean(),
                   "reward_scale": scale, "train_success": ep["success"].mean(),
                   "train_final_dense": ep["dense"][:, -1].mean(),
                   "mean_abs_offset": jnp.sum(jnp.abs(offsets(ep))) / (P * T * jnp.maximum(mask.sum(), 1)),
                   "critic_loss": jnp.nanmean(losses),
                   "eval_success": jnp.mean(ev["success"]), "eval_success_per_placement": ev["success"],
                   "eval_offset": ev["mean_abs_offset"],
                   # Features too: XLA:CPU's min/max can turn a NaN into a finite cost.
                   "nonfinite": ~(jnp.isfinite(returns).all() & jnp.isfinite(ep["z"]).all()
                                  & jnp.isfinite(ep["a_r"]).all()
                                  & jax.tree.reduce(lambda a, b: a & jnp.isfinite(b).all(),
                                                    acting_params(agent), jnp.asarray(True)))}
        return Carry(rng, agent, replay, scale, frames, updates, c.round + 1), metrics

    round_fn = interleaved_round if config.schedule == "interleaved" else one_round

    def rounds(carry, ctx, n: int, start=0):
        """n rounds from round index `start`.  Keep `start` unbatched when vmapping over seeds: the
        round index then is too, and the update and evaluation gates stay real branches, not selects."""
        return jax.lax.scan(lambda c, r: round_fn(ctx, c, r), carry, start + jnp.arange(n))

    def train(rng):
        k_bc, k_rl = jax.random.split(rng)
        bc_params, bc_losses = pretrain(k_bc)
        carry, ctx = init(k_rl, bc_params)
        base_eval = evaluate(ctx, None, eval_placements)
        carry, metrics = rounds(carry, ctx, config.rounds)
        return carry, {"bc_losses": bc_losses, "base_eval_success": base_eval["success"], "rounds": metrics}

    return Program(pretrain, init, rounds, evaluate, train, rollout, episode_rewards)
