"""`python -m experiments.run`: FISH, its base policies and the paper's baselines on the simulated tasks.

With no flags: FISH on peg-in-cup, 5 seeds, 2000 online frames each, outputs in
runs/peg_in_cup-fish.  See --help for the flags.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".jax_cache")))
os.environ.setdefault("MUJOCO_GL", "egl")

METHODS = {"fish": "FISH: base policy + residual learned online with OT rewards (the default)",
           "openloop": "base only: replay the demo whose first frame is nearest in encoder space",
           "vinn": "base only: kNN with locally weighted regression on the BC encoder's features",
           "bc": "base only: the BC policy of phase 1",
           "rot": "ROT: the BC policy (encoder too) fine-tuned online by DDPG with the OT reward, soft Q-filter",
           "rdac": "RDAC: ROT's agent with a DAC discriminator's reward instead of OT",
           "irl": "IRL from scratch: ROT's agent from BC's random initialisation, no BC term",
           "reward-check": "does the OT reward rank successful rollouts above failed ones? (no training)"}

# Named flags that set one config field each (shortcuts for --set FIELD=VALUE).
SHORTCUTS = {"frames": "frames", "parallel_envs": "parallel_envs", "eval_every": "eval_every", "base": "base",
             "reward": "reward", "ot_cost": "ot_cost", "ot_features": "ot_features", "ot_dims": "ot_dims",
             "agent_features": "agent_features", "encoder": "encoder", "bc_steps": "bc_steps",
             "bc_batch": "bc_batch", "bc_pad": "bc_pad", "bc_aux": "bc_aux_weight", "seed_frames": "seed_frames",
             "schedule": "schedule", "ddpg_hidden": "ddpg.hidden", "ddpg_batch": "ddpg.batch_size",
             "guidance": "guidance", "offset_reg": "ddpg.offset_reg", "encoder_weights": "encoder_weights"}


def _default(cfg, field):
    value = cfg
    for part in field.split("."):
        value = getattr(value, part)
    return value


def parse_args(argv=None):
    import envs
    from fish_jax.encoder import HEADS
    from fish_jax.ot import COSTS
    from fish_jax.recipes import RECIPES, TaskFacts, make_config
    from fish_jax.train import AGENT_FEATURES, BASES, GUIDANCE, OT_FEATURES
    fish = make_config("fish", TaskFacts())
    p = argparse.ArgumentParser(prog="python -m experiments.run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    run = p.add_argument_group("the run")
    run.add_argument("--task", default="peg_in_cup", help=f"one of: {', '.join(envs.TASKS)} (default: %(default)s)")
    run.add_argument("--method", default="fish", help=f"one of: {', '.join(METHODS)} (default: %(default)s)")
    run.add_argument("--recipe", default="fish", help=f"one of: {', '.join(RECIPES)} (default: %(default)s)")
    run.add_argument("--seeds", default="5", help="a count (5 -> seeds 0..4) or a comma list (0,3,7) (default: %(default)s)")
    run.add_argument("--eval-placements", default=None, help=".npy [N, P] placements for the final evaluation "
                                                               "(default: the task's fixed set)")
    run.add_argument("--demos", default=None, help=".npz demos (default: the scripted expert's, cached)")
    run.add_argument("--list", action="store_true", help="print the tasks, methods and recipes, and exit")

    def shortcut(group, flag, help, **kw):
        field = SHORTCUTS[flag.lstrip("-").replace("-", "_")]
        group.add_argument(flag, default=None, help=f"{help} (--set {field}; fish recipe: {_default(fish, field)})", **kw)

    rec = p.add_argument_group("FISH's recipe (each flag sets one field of the recipe's config)")
    rec.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                     help="set any config field, dotted for DDPG's (e.g. ddpg.std=0.1); repeatable")
    shortcut(rec, "--frames", "online frames per seed, at most (whole rounds)", type=int)
    shortcut(rec, "--parallel-envs", "episodes rolled out in parallel per round", type=int)
    shortcut(rec, "--encoder", "encoder head: the paper's dense layer or spatial-softmax keypoints", choices=HEADS)
    shortcut(rec, "--bc-steps", "BC pretraining steps", type=int)
    shortcut(rec, "--bc-batch", "BC batch size", type=int)
    shortcut(rec, "--bc-pad", "BC random-shift pad in pixels", type=int)
    shortcut(rec, "--bc-aux", "weight of BC's remaining-motion target, 0 = the paper's BC", type=float)
    shortcut(rec, "--ot-features", "what the OT reward compares: z, or relational keypoint features",
             choices=OT_FEATURES)
    shortcut(rec, "--ot-cost", "OT reward's cost between frame features", choices=COSTS)
    shortcut(rec, "--ot-dims", "comma list of z's indices the OT reward compares (None: all)")
    shortcut(rec, "--agent-features", "what the actor and critic see: z, relational, or deviation "
                                      "(relational beside its deviation from the replayed demo's)",
             choices=AGENT_FEATURES)
    shortcut(rec, "--seed-frames", "online frames before the first update", type=int)
    shortcut(rec, "--ddpg-hidden", "actor/critic hidden width (the authors': 1024)", type=int)
    shortcut(rec, "--ddpg-batch", "DDPG batch size", type=int)

    abl = p.add_argument_group("the paper's ablations",
                               "base-action conditioning off: --set ddpg.use_base_action=false; the encoder "
                               "is frozen online (the paper's fixed encoder) in every recipe")
    shortcut(abl, "--base", "FISH's base policy (base choice; the paper's recipe takes the task's own)", choices=BASES)
    shortcut(abl, "--guidance", "the offsets' subspace: the task's guided axes, its semi-guided ones, or all",
             choices=GUIDANCE)
    shortcut(abl, "--offset-reg", "offset regularisation by the soft Q-filter, its weight (the authors': 0.03)",
             type=float)
    shortcut(abl, "--encoder-weights", "a .npz of your own encoder weights (fish_jax.encoder_weights) in place "
                                       "of BC's encoder, frozen; none ship with the project", metavar="PATH")
    shortcut(abl, "--schedule", "updates after each round of P episodes, or during them (with --parallel-envs 1: "
                                "an update every 2 steps inside the episode, the authors' schedule)",
             choices=("rounds", "interleaved"))

    diag = p.add_argument_group("diagnostics")
    shortcut(diag, "--reward", "OT reward, or the env's privileged dense reward", choices=("ot", "oracle"))
    diag.add_argument("--observation", default="pixels", choices=("pixels", "state"),
                      help="state: the env's privileged state features in place of the BC encoder "
                           "(no phase 1, no reward check, nothing rendered) (default: %(default)s)")
    diag.add_argument("--skip-reward-check", action="store_true", help="skip the OT reward check (quick runs, tests)")

    io = p.add_argument_group("output and resume")
    io.add_argument("--out", default=None, help="output directory (default: runs/<task>-<method>)")
    io.add_argument("--cache-dir", default=None, help="demos and phase-1 encoders (default: ./cache)")
    io.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    io.add_argument("--overwrite", action="store_true", help="delete an existing --out first")
    io.add_argument("--chunk", type=int, default=2, help="rounds per compiled chunk: progress and checkpoints "
                                                         "(default: %(default)s)")
    shortcut(io, "--eval-every", "evaluate every N rounds (0: only at the end)", type=int)
    io.add_argument("--no-media", action="store_true", help="skip plots and GIFs")

    env_int = lambda name, default: int(os.environ.get(name, default))
    dev = p.add_argument_group("devices and processes (the seeds spread over them; README, \"Scale out\")")
    dev.add_argument("--devices", type=int, default=None,
                     help="devices per process: on a CPU that many host devices, at most one per core "
                          "(default: every GPU, or one per CPU core)")
    dev.add_argument("--coordinator", default=os.environ.get("JAX_COORDINATOR_ADDRESS"),
                     help="HOST:PORT of process 0, for a run over several processes "
                          "(default: $JAX_COORDINATOR_ADDRESS)")
    dev.add_argument("--num-processes", type=int, default=env_int("JAX_NUM_PROCESSES", 1),
                     help="processes in the run (default: $JAX_NUM_PROCESSES or 1)")
    dev.add_argument("--process-id", type=int, default=env_int("JAX_PROCESS_ID", 0),
                     help="this process's index, 0 writes the outputs (default: $JAX_PROCESS_ID or 0)")
    dev.add_argument("--coordinator-timeout", type=int, default=60,
                     help="seconds to wait for every process to join (default: %(default)s)")
    args = p.parse_args(argv)
    if args.list:
        print(listing())
        sys.exit(0)
    if args.task not in envs.TASKS:
        p.error(f"unknown task {args.task!r}; valid tasks: {', '.join(envs.TASKS)}")
    if args.method not in METHODS:
        p.error(f"unknown method {args.method!r}; valid methods: {', '.join(METHODS)}")
    if args.recipe not in RECIPES:
        p.error(f"unknown recipe {args.recipe!r}; valid recipes: {', '.join(RECIPES)}")
    try:
        if "," in args.seeds or args.seeds.strip().startswith("["):
            args.seed_list = [int(s) for s in args.seeds.strip("[] ").split(",") if s.strip()]
        else:
            args.seed_list = list(range(int(args.seeds)))
    except ValueError:
        p.error(f"--seeds must be a count or a comma list of integers, got {args.seeds!r}")
    if not args.seed_list or len(set(args.seed_list)) != len(args.seed_list):
        p.error("--seeds must name at least one seed, without repeats (a count N >= 1 means seeds 0..N-1; "
                "a single seed s is written 's,')")
    if args.method == "reward-check" and args.observation == "state":
        p.error("the reward check tests the BC encoder: it has no meaning with --observation state")
    if args.resume and args.overwrite:
        p.error("--resume and --overwrite exclude each other")
    if args.chunk < 1:
        p.error("--chunk must be >= 1")
    if args.num_processes < 1:
        p.error("--num-processes must be >= 1")
    from experiments.devices import DeviceError, configure
    try:  # before anything starts JAX's backend (the task's MJX model below does)
        args.mesh = configure(args.devices, args.coordinator, args.num_processes, args.process_id,
                              args.coordinator_timeout)
    except DeviceError as e:
        p.error(str(e))
    args.overrides = [f"{field}={getattr(args, flag)}" for flag, field in SHORTCUTS.items()
                      if getattr(args, flag) is not None] + list(args.set)
    try:  # every override checked before anything is written
        from experiments.pipeline import build_config
        build_config(args, envs.make(args.task))
    except ValueError as e:
        p.error(str(e))
    args.out = args.out or os.path.join("runs", f"{args.task}-{args.method}")
    return args


def listing() -> str:
    """The tasks, methods and recipes, one line each."""
    import envs
    from envs.tasks import REGISTRY
    from fish_jax.recipes import RECIPE_DOCS
    def first_sentence(cls):  # the class's own docstring, else its module's (a dataclass makes one up)
        doc = cls.__doc__ or ""
        if doc.startswith(cls.__name__ + "("):
            doc = sys.modules[cls.__module__].__doc__ or ""
        paragraph = " ".join(doc.strip().split("\n\n")[0].split())
        return paragraph.split(". ")[0].rstrip(".") + "." if paragraph else ""  # its first sentence
    lines = ["tasks:"] + [f"  {name:22s} {first_sentence(REGISTRY[name])}" for name in envs.TASKS]
    lines += ["methods:"] + [f"  {name:22s} {doc}" for name, doc in METHODS.items()]
    lines += ["recipes:"] + [f"  {name:22s} {doc}" for name, doc in RECIPE_DOCS.items()]
    return "\n".join(lines)


def fail(msg: str) -> None:
    print(f"error: {msg}", file=sys.stderr)
    sys.exit(2)


def load_placements(path, env):
    import numpy as np
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as e:
        fail(f"--eval-placements {path!r} is not a readable .npy file ({type(e).__name__})")
    try:
        return env.validate_placements(arr, what=f"--eval-placements {path!r}")
    except ValueError as e:
        fail(str(e))


def main(argv=None):
    args = parse_args(argv)
    from experiments import devices
    out = args.out
    if os.path.exists(out) and os.listdir(out):
        if not args.overwrite and not args.resume:
            fail(f"--out {out!r} exists; pass --resume to continue it or --overwrite to replace it")
    elif args.resume:
        fail(f"--resume: nothing to resume in {out!r}")
    devices.barrier("outputs checked")  # every process has looked before process 0 writes
    if args.overwrite and devices.is_primary() and os.path.exists(out):
        shutil.rmtree(out)

    import envs
    from experiments import common
    try:
        env = envs.make(args.task)
    except ValueError as e:
        fail(str(e))
    eval_placements = None if args.eval_placements is None else load_placements(args.eval_placements, env)

    try:
        demos = common.get_demos(env, args.demos, args.cache_dir or common.DEFAULT_CACHE)
    except ValueError as e:
        fail(str(e))
    from experiments.pipeline import run_experiment
    from fish_jax.train import ConfigError
    try:
        return run_experiment(args, env, demos, eval_placements, args.mesh)
    except (ConfigError, common.CheckpointError, FloatingPointError) as e:
        fail(str(e))
    except KeyboardInterrupt:
        print("\ninterrupted; continue with --resume", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
