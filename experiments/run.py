"""`python -m experiments.run`: FISH and its base policies on the simulated tasks.

With no flags: FISH on peg-in-cup, 5 seeds, 2000 online frames each, outputs in
runs/peg_in_cup-fish.  See --help for the flags.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
os.environ.setdefault("MUJOCO_GL", "egl")

METHODS = ("fish", "openloop", "vinn", "bc", "reward-check")


def parse_args(argv=None):
    import envs
    from experiments import common
    from fish_jax.encoder import HEADS
    from fish_jax.ot import COSTS
    from fish_jax.train import AGENT_FEATURES, BASES, OT_FEATURES
    p = argparse.ArgumentParser(prog="python -m experiments.run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="peg_in_cup", help=f"one of: {', '.join(envs.TASKS)}")
    p.add_argument("--method", default="fish", help=f"one of: {', '.join(METHODS)}")
    p.add_argument("--seeds", default="5", help="a count (5 -> seeds 0..4) or a comma list (0,3,7)")
    p.add_argument("--frames", type=int, default=2000, help="online frames per seed (FISH)")
    p.add_argument("--parallel-envs", type=int, default=10, help="episodes rolled out in parallel per round")
    p.add_argument("--eval-every", type=int, default=1, help="evaluate every N rounds")
    p.add_argument("--eval-placements", default=None, help=".npy [N, P] placements for the final evaluation")
    p.add_argument("--demos", default=None, help=".npz demos (default: the scripted expert's, cached)")
    p.add_argument("--base", default=None, choices=BASES,
                   help="FISH's base policy (default: per task and encoder: open-loop on peg-in-cup with the "
                        "keypoint encoder, else the task's own, the paper's VINN for the xArm-like tasks)")
    p.add_argument("--reward", default="ot", choices=("ot", "oracle"), help="OT reward or privileged dense reward")
    p.add_argument("--ot-cost", default=None, choices=COSTS,
                   help="OT reward's cost between frame features: the paper's cosine or Euclidean "
                        "(default: per task and encoder)")
    p.add_argument("--ot-features", default=None, choices=OT_FEATURES,
                   help="what the OT reward compares: z, or (keypoint encoder) the robot keypoints "
                        "relative to the placed object's, roles read off the demos (default: per task and encoder)")
    p.add_argument("--ot-dims", default=None,
                   help="comma list of z's indices the OT reward compares (e.g. peg-in-cup's relative "
                        "state features with --observation state: 2,5,6,7)")
    p.add_argument("--agent-features", default=None, choices=AGENT_FEATURES,
                   help="what the actor and critic see: z (the paper's), or (keypoint encoder) relational: the "
                        "robot keypoints' offsets from the placed object's, or deviation: those beside their "
                        "deviation from the chosen demo's at the same step (default: per task and encoder)")
    p.add_argument("--observation", default="pixels", choices=("pixels", "state"),
                   help="state: the env's privileged state features in place of the BC encoder "
                        "(a perception-free diagnostic: no phase 1, no reward check, nothing rendered)")
    p.add_argument("--bc-steps", type=int, default=None, help="BC pretraining steps (default: per task)")
    p.add_argument("--bc-batch", type=int, default=32, help="BC batch size")
    p.add_argument("--bc-pad", type=int, default=None, help="BC random-shift pad in pixels (default: per task)")
    p.add_argument("--encoder", default=None, choices=HEADS,
                   help="encoder head: the paper's dense layer or a spatial-softmax keypoint layer (default: per task)")
    p.add_argument("--bc-aux", type=float, default=None,
                   help="weight of BC's remaining-motion target, 0 = the paper's BC (default: per task)")
    p.add_argument("--seed-frames", type=int, default=260, help="online frames before the first update")
    p.add_argument("--schedule", default="rounds", choices=("rounds", "interleaved"),
                   help="updates after each round of P episodes, or during them (with --parallel-envs 1: "
                        "an update every 2 steps inside the episode, the authors' schedule)")
    p.add_argument("--ddpg-hidden", type=int, default=None,
                   help="actor/critic hidden width (default: per task; the authors' is 1024)")
    p.add_argument("--ddpg-batch", type=int, default=256, help="DDPG batch size")
    p.add_argument("--chunk", type=int, default=2, help="rounds per compiled chunk (progress + checkpoint)")
    p.add_argument("--out", default=None, help="output directory (default runs/<task>-<method>)")
    p.add_argument("--cache-dir", default=None, help="phase-1 cache (default ./cache)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--overwrite", action="store_true", help="delete an existing --out first")
    p.add_argument("--skip-reward-check", action="store_true", help="skip the OT reward check (quick runs, tests)")
    p.add_argument("--no-media", action="store_true", help="skip plots and GIFs")
    args = p.parse_args(argv)
    if args.task not in envs.TASKS:
        p.error(f"unknown task {args.task!r}; valid tasks: {', '.join(envs.TASKS)}")
    if args.method not in METHODS:
        p.error(f"unknown method {args.method!r}; valid methods: {', '.join(METHODS)}")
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
    if args.bc_pad is not None and args.bc_pad < 0:
        p.error("--bc-pad must be >= 0")
    if args.ot_dims is not None:
        try:
            args.ot_dims = tuple(int(i) for i in args.ot_dims.split(",") if i.strip())
        except ValueError:
            p.error(f"--ot-dims must be a comma list of integers, got {args.ot_dims!r}")
    if args.bc_aux is not None and args.bc_aux < 0:
        p.error("--bc-aux must be >= 0")
    for name in ("frames", "parallel_envs", "eval_every", "chunk", "bc_batch", "ddpg_hidden", "ddpg_batch"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    args.out = args.out or os.path.join("runs", f"{args.task}-{args.method}")
    return args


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
    out = args.out
    if os.path.exists(out) and os.listdir(out):
        if args.overwrite:
            shutil.rmtree(out)
        elif not args.resume:
            fail(f"--out {out!r} exists; pass --resume to continue it or --overwrite to replace it")
    elif args.resume:
        fail(f"--resume: nothing to resume in {out!r}")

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
        return run_experiment(args, env, demos, eval_placements)
    except (ConfigError, common.CheckpointError, FloatingPointError) as e:
        fail(str(e))
    except KeyboardInterrupt:
        print("\ninterrupted; continue with --resume", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
