"""One experiment: phase 1 (cached), reward check, online rounds with checkpoints, evaluation, outputs."""
from __future__ import annotations

import concurrent.futures
import csv
import dataclasses
import gc
import hashlib
import json
import os
import shutil
import sys
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments import common, devices, plots
from experiments.reward_check import (N_PERTURBED, N_PLACEMENTS, make_reward_check, plot as plot_reward_check,
                                      rollouts_per_check, summarize)
from experiments.diagnostics.state import state_overrides
from fish_jax.ddpg import DDPGConfig
from fish_jax.encoder_weights import weights_digest
from fish_jax.recipes import make_config
from fish_jax.sharding import over_seeds, pad_seeds, padded_count, put_seeds, seed_sharding, to_host
from fish_jax.train import ONLINE_METHODS, TrainConfig, acting_params, make_train, method_overrides

# Compiled programs kept for the life of the process, keyed by everything that shapes
# them: a later run in the same process (a resume, a notebook, the test suite) skips
# compilation.  JAX's persistent cache cannot do this: lowering the same program twice
# in one process can give equivalent modules that differ in text (helper functions
# numbered or outlined differently), so their cache keys differ.  Code edited inside a
# running process (a notebook's reload) needs `_COMPILED.clear()`.
_COMPILED: dict = {}


def program_key(record: dict, env, demos) -> str:
    """What a run's compiled programs depend on: its config, the task's definition, the demos' bytes."""
    h = hashlib.sha1(json.dumps(record, sort_keys=True, default=float).encode())
    h.update(repr((env.task, env.image_size, env.frame_stack, env.render, env.shadows, env.views, env.full_width_views)).encode())
    h.update(np.ascontiguousarray(demos.pixels).tobytes())
    h.update(np.ascontiguousarray(demos.actions).tobytes())
    return h.hexdigest()


def _compile_key(key: str, tag: str, args) -> tuple:
    shapes = jax.tree.map(lambda x: (tuple(np.shape(x)), str(jnp.result_type(x))), args)
    return key, tag, str(jax.tree.structure(args)), str(jax.tree.leaves(shapes))


def compiled(key: str, tag: str, fn, *args):
    """`jax.jit(fn)` lowered and compiled for `args`, reused for the same key, tag and argument
    shapes (waiting for it if `compile_ahead` has it under way)."""
    full = _compile_key(key, tag, args)
    entry = _COMPILED.get(full)
    if isinstance(entry, concurrent.futures.Future):
        try:
            entry = entry.result()
        except Exception:  # compiled again here, where its error surfaces
            entry = None
    if entry is None:
        entry = jax.jit(fn).lower(*args).compile()
    _COMPILED[full] = entry
    return entry


def forget_compiled() -> None:
    """Drop the programs `compiled` keeps and JAX's own caches, freeing their machine code.
    A process that compiles many runs' programs (the tables' matrix) otherwise reaches the
    kernel's limit on memory maps (vm.max_map_count, 65530 by default), where LLVM fails
    to allocate and the process crashes."""
    _COMPILED.clear()
    jax.clear_caches()
    gc.collect()


def memory_map_count() -> int | None:
    """How many memory maps this process holds (None where /proc does not tell)."""
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:
        return None


def memory_maps_near_limit(fraction: float = 0.4) -> bool:
    """Whether this process holds more than `fraction` of the kernel's limit on memory maps
    (False where /proc does not tell)."""
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            limit = int(f.read())
    except (OSError, ValueError):
        return False
    count = memory_map_count()
    return count is not None and count > fraction * limit


def compile_ahead(jobs) -> None:
    """Compile `jobs`, (key, tag, fn, args) tuples whose args may be `jax.ShapeDtypeStruct`s,
    one after another in a background thread, for `compiled` to pick up. XLA compiles on
    one core, outside the GIL, so the other core's work goes on meanwhile."""
    todo = []
    for key, tag, fn, args in jobs:
        full = _compile_key(key, tag, args)
        if full not in _COMPILED:
            _COMPILED[full] = concurrent.futures.Future()
            todo.append((_COMPILED[full], fn, args))

    def work():
        for future, fn, args in todo:
            try:
                future.set_result(jax.jit(fn).lower(*args).compile())
            except BaseException as e:
                future.set_exception(e)
    threading.Thread(target=work, daemon=True).start()  # daemon: Ctrl-C need not wait for it


def _progress_width() -> int:
    """The progress line's width: on a terminal, its width less one (a full line would wrap,
    and a carriage return then redraws only its last row); into a log or a pipe, 150."""
    if not sys.stderr.isatty():
        return 150
    return max(shutil.get_terminal_size((151, 24)).columns - 1, 20)


def _progress(msg):
    """Redraw the progress line on stderr with `msg`; a message ending in a newline stays."""
    width = _progress_width()
    sys.stderr.write("\r" + msg.rstrip("\n")[:width].ljust(width) + ("\n" if msg.endswith("\n") else ""))
    sys.stderr.flush()


def bc_progress_printer(n_seeds: int, steps: int, t0: float, at_a_time: int = 1, runs: int | None = None,
                        quiet: bool = False):
    """The progress line of phase 1 (`Program.pretrain`'s callback, called every k steps of
    some seed, from any thread): seeds, steps done over all seeds, elapsed time and the time
    left at the rate since the first report of every seed running at once (which excludes
    the compile). Each report is one seed's next k steps; k is the first step reported.
    The estimate takes `at_a_time` seeds to run to the end, so when the seed count is not a
    multiple of it, it reads low (up to about a quarter, 5 seeds 2 at a time) until the
    last seed runs alone. `runs` (default `n_seeds`) counts the seed programs that report,
    padding copies included (each report then counts n_seeds / runs of its steps); `quiet`
    reports nothing (a process other than the one that prints)."""
    if at_a_time < 1:
        raise ValueError(f"at_a_time must be >= 1, got {at_a_time}")
    share = n_seeds / (runs or n_seeds)
    lock = threading.Lock()
    seen = {"done": 0, "reports": 0, "every": None, "first": None, "left": None}
    total = n_seeds * steps

    def report(step):
        if quiet:
            return
        with lock:
            now = time.time()
            seen["every"] = seen["every"] or int(step)
            seen["done"] = min(total, seen["done"] + seen["every"] * share)
            done = int(round(seen["done"]))
            seen["reports"] += 1
            if seen["first"] is None and seen["reports"] >= min(at_a_time, n_seeds):
                seen["first"] = (done, now)
            d0, t_first = seen["first"] or (done, now)
            # re-estimated once every running seed has reported again (the rate in between
            # would count one seed's steps over all seeds' time)
            if done > d0 and seen["reports"] % at_a_time == 0:
                seen["left"] = (total - done) * (now - t_first) / (done - d0)
            left = seen["left"]
            _progress(f"phase 1: BC pretraining, {n_seeds} seed(s), {at_a_time} at a time, {done}/{total} steps  "
                      f"[{(now - t0) / 60:.1f} min" + (f", ~{left / 60:.1f} min left]" if left is not None else "]"))
    return report


def build_config(args, env) -> TrainConfig:
    """A run's complete config: the recipe (`args.recipe`) for the task's facts, with the
    named flags and then `--set`'s FIELD=VALUE strings applied (`args.overrides`)."""
    overrides = list(args.overrides)
    if args.observation == "state":  # the perception-free diagnostic (experiments.diagnostics.state)
        overrides = state_overrides(env) + overrides
    given = {o.split("=", 1)[0] for o in overrides}
    if "ot_dims" in given and "ot_features" not in given:  # dims select from z
        overrides = ["ot_features=z"] + overrides
    method = "fish" if args.method == "reward-check" else args.method
    cfg = make_config(args.recipe, common.task_facts(env), method_overrides(method) + overrides)
    return cfg.replace(method=method)


# TrainConfig fields removed from the code, each at the value that ran what remains: in
# an old run's record they count as equal at that value (a resume of the same config).
RETIRED_FIELDS = {"play_episodes": 0, "bc_motion_weight": 1.0, "bc_play_batch": 8, "object_frame": "each",
                  "views": 1, "keypoints_per_view": False, "encoder_filters": 32, "observation": "pixels",
                  "privileged": [], "agent_object": "each", "ot_object": "each"}


def config_differences(old: dict, record: dict) -> set:
    """Keys whose values differ between a run's saved config record and this run's (DDPG's
    fields dotted, "ddpg.actor_lr", and only those this run's record holds).  A field
    missing from the old record (added to the code after that run) counts as equal when
    this run leaves it at its default, which keeps the old behaviour; one removed since
    (RETIRED_FIELDS) counts as equal at the value that ran what remains."""
    old = {k: v for k, v in old.items() if k in record or RETIRED_FIELDS.get(k, object()) != v}
    defaults = _json_defaults(TrainConfig, skip=("ddpg",))
    defaults["recipe"] = "fish"  # runs recorded before recipes had names ran the fish recipe
    # The demos are judged by their source (their bytes differ from CPU to CPU); a record
    # made before sources were recorded, by their bytes.
    unjudged = "demos" if "demos_source" in old else "demos_source"
    diff = {k for k in (set(old) | set(record)) - {"ddpg", unjudged}
            if (old[k] if k in old else defaults.get(k, object())) != record.get(k)}
    if "ddpg" in record:
        old_ddpg, ddpg_defaults = old.get("ddpg", {}), _json_defaults(DDPGConfig)
        diff |= {f"ddpg.{k}" for k, v in record["ddpg"].items()
                 if old_ddpg.get(k, ddpg_defaults.get(k, object())) != v}
    return diff


def _json_defaults(cls, skip=()) -> dict:
    return json.loads(json.dumps({f.name: f.default for f in dataclasses.fields(cls)
                                  if f.name not in skip and f.default is not dataclasses.MISSING}, default=float))


def same_demos(old: dict, record: dict) -> bool:
    """Whether two config records name the same demos (`config_differences`' rule)."""
    keys = ("demos", "demos_source")
    return not config_differences({k: old[k] for k in keys if k in old}, {k: record[k] for k in keys})


def run_encoders(phase1_checkpoint: str, program, k_bc):
    """A run's phase-1 encoders (host arrays, stacked over its seeds) from its checkpoint."""
    like = jax.eval_shape(jax.vmap(lambda k: program.pretrain(k)[0]), k_bc)
    return jax.tree.map(np.asarray, common.load_tree(phase1_checkpoint, like)[0])


def config_record(args, cfg: TrainConfig, demos, demos_source: str) -> dict:
    """The run's config as its config.json records it: what `config_differences` compares
    (`demos_source`: `common.demos_source`; `demos` None for a record that only reads
    finished runs, which are judged by their demos' source)."""
    rec = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "ddpg"}
    # DDPG's settings as the run reads them: all for online rounds, the residual's reach for
    # the reward check alone, none for a base's evaluation
    if cfg.rounds:
        rec["ddpg"] = dataclasses.asdict(cfg.ddpg)
    else:
        rec["ddpg"] = {"offset_scale": cfg.ddpg.offset_scale} if args.method == "reward-check" else {}
    rec.update(task=args.task, method=args.method, recipe=args.recipe, seeds=args.seed_list,
               demos=None if demos is None else common.demos_digest(demos), demos_source=demos_source,
               rounds=cfg.rounds)
    return json.loads(json.dumps(rec, default=float))


def phase1(program, cfg, env, demos, seeds, k_bc, cache_dir, mesh=None):
    """BC params per seed (host arrays, stacked), from the cache where present (keyed by
    task, seed, recipe, demos); the missing seeds trained as many at a time as the mesh
    (default: one device) has devices, one per device, each cached when its group is done."""
    mesh = mesh or devices.configure(1)
    digest = common.demos_digest(demos)
    variant = "" if cfg.encoder == "dense" else f"_{cfg.encoder}"  # the paper's recipe keeps the old names
    variant += f"_aux{cfg.bc_aux_weight:g}" if cfg.bc_aux_weight else ""
    variant += f"_obj{cfg.bc_object_weight:g}x{cfg.bc_object_frames}" if cfg.bc_object_weight else ""
    variant += f"_eq{cfg.bc_equivariance_weight:g}" if cfg.bc_equivariance_weight else ""
    variant += f"_weights{weights_digest(cfg.encoder_weights)}" if cfg.encoder_weights else ""
    paths = [os.path.join(cache_dir, env.name,
                          f"bc_seed{s}_steps{cfg.bc_steps}_b{cfg.bc_batch}_pad{cfg.bc_pad}{variant}_{digest}")
             for s in seeds]
    missing = [i for i, p in enumerate(paths) if not os.path.exists(p)]
    like = jax.eval_shape(program.pretrain, k_bc[0])
    trained = {}
    if missing:
        t0 = time.time()
        per = mesh.size
        groups = [missing[i:i + per] for i in range(0, len(missing), per)]
        _progress(f"phase 1: BC pretraining {len(missing)} seed(s), {cfg.bc_steps} steps, {per} at a time ...")
        # One seed per device, each a single-seed program: one seed's BC gains little from
        # a second core (1.26x), and under vmap an encoder chunk would hold every seed's
        # images, past the cache it is sized for (docs/phase1-devices.md).  A short last
        # group is padded with copies of its last seed.
        # each process counts the reports of its own devices
        printer = bc_progress_printer(len(missing), cfg.bc_steps, t0, min(per, len(missing)),
                                      runs=len(groups) * len(mesh.local_devices), quiet=not devices.is_primary())
        train_group = jax.jit(over_seeds(lambda k: jax.lax.map(lambda kk: program.pretrain(kk, printer), k), mesh))
        for group in groups:
            with devices.interrupts_deferred("\ninterrupted: the seeds running in phase 1 finish and are cached first"):
                params, losses = to_host(train_group(put_seeds(pad_seeds(k_bc[np.array(group)], per), mesh)))
                for j, i in enumerate(group):  # an interrupt keeps every finished group
                    trained[i] = jax.tree.map(lambda x: x[j], (params, losses))
                    if devices.is_primary():
                        common.save_tree(paths[i], trained[i], {"seed": seeds[i], "bc_steps": cfg.bc_steps})
        final_loss = (f", final BC loss {np.stack([trained[i][1] for i in missing])[:, -50:].mean():.5f}"
                      if cfg.bc_steps else " (no BC steps: the initial parameters)")
        _progress(f"phase 1: done in {time.time() - t0:.0f} s{final_loss}\n")
    loaded = [trained[i][0] if i in trained else common.load_tree(p, like)[0][0] for i, p in enumerate(paths)]
    return jax.tree.map(lambda *x: np.stack([np.asarray(v) for v in x]), *loaded)


def reward_check(args, env, demos, cfg, bc_params, keys, out, mesh):
    """The OT-reward check for every seed's encoder (`bc_params` padded and placed on the
    mesh); saved as reward_check.json/png in `out`."""
    t0 = time.time()
    _progress(f"reward check: compiling the expert's, the base's and {N_PERTURBED} perturbed rollouts on "
              f"{N_PLACEMENTS} placements x {len(keys)} seed(s) ...")
    check = jax.jit(over_seeds(jax.vmap(make_reward_check(env, demos.pixels, demos.actions, cfg)), mesh))
    seed_keys = jax.vmap(lambda k: jax.random.fold_in(k, 7))(keys)
    seed_keys = put_seeds(pad_seeds(seed_keys, padded_count(len(keys), mesh)), mesh)
    check = check.lower(bc_params, seed_keys).compile()
    _progress(f"reward check: running {rollouts_per_check() * len(keys)} rollouts (compiled in {time.time() - t0:.0f} s) ...")
    rc = jax.tree.map(lambda x: x[:len(keys)], to_host(check(bc_params, seed_keys)))
    per_seed = [summarize(jax.tree.map(lambda x: x[i], rc)) for i in range(len(keys))]
    summary = {"per_seed": per_seed,
               "pairwise_accuracy_mean": float(np.mean([s["pairwise_accuracy"] for s in per_seed])),
               "spearman_mean": float(np.mean([s["spearman_return_vs_neg_distance"] for s in per_seed]))}
    if devices.is_primary():
        write_json(os.path.join(out, "reward_check.json"), summary)
    if not args.no_media and devices.is_primary():
        plot_reward_check(jax.tree.map(lambda x: x[0], rc), os.path.join(out, "reward_check.png"))
    _progress(f"reward check: pairwise accuracy {summary['pairwise_accuracy_mean']:.3f}, "
              f"Spearman {summary['spearman_mean']:.3f}\n")
    return {**summary, "seconds": time.time() - t0}


def write_json(path, obj, indent=2):
    """`obj` as JSON at `path`, written beside and renamed (another process may be reading it)."""
    with open(path + ".tmp", "w") as f:
        json.dump(obj, f, indent=indent)
    os.replace(path + ".tmp", path)


def run_experiment(args, env, demos, eval_placements, mesh=None):
    """One run (the CLI's `args`), its seeds spread over `mesh` (default: one device); on
    several processes every process calls this, and process 0 writes the outputs."""
    t_start = time.time()
    mesh = mesh or devices.configure(1)
    primary = devices.is_primary()
    timing = {}
    cfg = build_config(args, env)
    state_obs = cfg.encoder == "identity"  # the perception-free diagnostic: no BC, no encoder
    fns, train_demos = common.train_inputs(env, demos, cfg)
    program = make_train(fns, train_demos, cfg)
    cfg = cfg.for_env(fns)
    seeds = args.seed_list
    n_seeds, n_padded = len(seeds), padded_count(len(seeds), mesh)
    keys, k_bc, k_rl = common.seed_keys(seeds)
    out = args.out
    if primary:
        os.makedirs(out, exist_ok=True)
    record = config_record(args, cfg, demos, common.demos_source(env, args.demos, demos))
    cfg_path = os.path.join(out, "config.json")
    old_demos = record["demos"]
    if args.resume and os.path.exists(cfg_path):
        with open(cfg_path) as f:
            old = json.load(f)
        diff = config_differences(old, record)
        if diff:
            raise common.CheckpointError(f"--resume: {out} was made with a different config ({sorted(diff)})")
        old_demos = old.get("demos", old_demos)
    cache_dir = args.cache_dir or common.DEFAULT_CACHE
    ckpt_dir = os.path.join(out, "checkpoints")
    latest = os.path.join(ckpt_dir, "latest")
    resuming = args.resume and os.path.exists(latest)
    phase1_ckpt = os.path.join(ckpt_dir, "phase1")

    # A resume reads the run's own encoders: BC on this machine's demos (other bytes on
    # another CPU) would not give the encoders its agent learned on.
    own_encoders = resuming and not state_obs and os.path.exists(phase1_ckpt)
    if resuming and not state_obs and not own_encoders and old_demos != record["demos"]:
        raise common.CheckpointError(f"--resume: {out} was made from demos with other bytes ({old_demos}; here "
                                     f"{record['demos']}) and keeps no phase-1 checkpoint to resume from")
    here_demos = record["demos"]  # the bytes of the demos this process builds its programs from
    if own_encoders:
        record = {**record, "demos": old_demos}  # the bytes its encoders and agent were made from
    if primary:
        write_json(cfg_path, record)

    t0 = time.time()
    if state_obs:  # the state diagnostic has no phase 1: the same empty parameters for every seed
        bc_host = {}
    elif own_encoders:
        bc_host = run_encoders(phase1_ckpt, program, k_bc)
    else:
        bc_host = phase1(program, cfg, env, demos, seeds, k_bc, cache_dir, mesh)
    timing["phase1_bc"] = time.time() - t0
    # Every seed-batched program below runs on the mesh, the seed axis padded to a multiple
    # of its size (fish_jax.sharding); outputs are cut back to the run's seeds on the host.
    bc_params = put_seeds(pad_seeds(bc_host, n_padded), mesh)
    k_rl = put_seeds(pad_seeds(k_rl, n_padded), mesh)
    unpad = lambda tree: jax.tree.map(lambda x: x[:n_seeds], to_host(tree))

    # the full DDPG config: a base's record leaves it out, its (unused) agent's init reads it
    # (keyed by the demos the programs are built from: a resume's record keeps its own bytes)
    key = (program_key({**record, "demos": here_demos, "ddpg": dataclasses.asdict(cfg.ddpg)}, env, demos)
           + f"-mesh{[d.id for d in mesh.devices.flat]}")
    init = over_seeds(jax.vmap(program.init, in_axes=(0, None) if state_obs else 0), mesh,
                      (0, None) if state_obs else 0)
    rounds_of = lambda n: over_seeds(lambda c, x, start: jax.vmap(lambda c, x: program.rounds(c, x, n, start))(c, x),
                                     mesh, (0, 0, None))
    # An argument of the evaluation, not a constant: another set of the same size (a
    # resume's --eval-placements) runs the compiled program again.
    placements = np.asarray(env.eval_placements if eval_placements is None else eval_placements, np.float32)
    online = cfg.method in ONLINE_METHODS  # the evaluation reads the learned actor
    reward_name = "discriminator" if cfg.method == "rdac" else cfg.reward
    final_eval = over_seeds(jax.vmap(lambda c, a, p: program.evaluate(c, a, p, not state_obs),
                                     in_axes=(0, 0 if online else None, None)), mesh,
                            (0, 0 if online else None, None))
    eval_tag = "final_eval"
    if args.method != "reward-check" and not resuming:
        # The online programs compile beside the reward check (a resumed carry is compiled
        # for as loaded, below).
        on_mesh = lambda tree: jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=seed_sharding(mesh)), tree)
        carry_like, ctx_like = on_mesh(jax.eval_shape(init, k_rl, bc_params))
        chunks = {min(args.chunk, cfg.rounds), cfg.rounds % args.chunk} - {0}
        compile_ahead([(key, "init", init, (k_rl, bc_params))]
                      + [(key, f"rounds{n}", rounds_of(n), (carry_like, ctx_like, jnp.int32(0))) for n in sorted(chunks)]
                      + [(key, eval_tag, final_eval, (ctx_like, acting_params(carry_like.agent) if online else None,
                                                      placements))])

    rc_summary = {"pairwise_accuracy_mean": None, "spearman_mean": None}
    rc_path = os.path.join(out, "reward_check.json")
    if args.method == "fish" and args.resume and os.path.exists(rc_path):
        with open(rc_path) as f:  # same config (checked above), so the same encoders: reuse the check
            rc_summary = json.load(f)
    elif args.method == "reward-check" or (args.method == "fish" and not args.skip_reward_check and not state_obs):
        rc_summary = reward_check(args, env, demos, cfg, bc_params, keys, out, mesh)
        timing["reward_check"] = rc_summary.pop("seconds")
    if args.method == "reward-check":
        return rc_summary

    _progress("phase 2: compiling the online rounds and the evaluation (a minute or more on a CPU) ..." if cfg.rounds
              else "compiling the evaluation ...")
    carry, ctx = compiled(key, "init", init, k_rl, bc_params)(k_rl, bc_params)
    meta = {"config": json.dumps(record, sort_keys=True)}
    history = []
    done_rounds = 0
    if resuming:
        def check(m):
            diff = config_differences(json.loads(m.get("config", "{}")), record)
            return f"its config differs in {sorted(diff)}" if diff else ""

        like = jax.tree.map(lambda x: jax.ShapeDtypeStruct((n_seeds,) + x.shape[1:], x.dtype), carry)
        loaded, m = common.load_tree(latest, like, check)
        carry = put_seeds(pad_seeds(loaded, n_padded), mesh)
        done_rounds = int(json.loads(m["round"]))
        with open(os.path.join(out, "history.json")) as f:
            history = json.load(f)[:done_rounds]
    elif not state_obs and primary and not os.path.exists(phase1_ckpt):
        common.save_tree(phase1_ckpt, bc_host, meta)

    t0 = time.time()
    compile_time = 0.0
    while done_rounds < cfg.rounds:
        n = min(args.chunk, cfg.rounds - done_rounds)
        tc = time.time()  # a lookup once the chunk size has been compiled
        rounds_n = compiled(key, f"rounds{n}", rounds_of(n), carry, ctx, jnp.int32(0))
        compile_time += time.time() - tc
        carry, metrics = rounds_n(carry, ctx, jnp.int32(done_rounds))
        metrics = unpad(metrics)
        bad = np.argwhere(metrics["nonfinite"])
        if len(bad):
            s, r = bad[0]
            raise FloatingPointError(f"non-finite values in training: seed {seeds[s]}, round {done_rounds + r} "
                                     f"(frames {metrics['frames'][s, r]})")
        for r in range(n):
            history.append({k: metrics[k][:, r].tolist() for k in metrics})
        done_rounds += n
        # History first, checkpoint second: a kill in between leaves extra history rows,
        # which a resume truncates to the checkpoint's round count.
        host_carry = unpad(carry)  # on every process: a collective with several
        if primary:
            write_json(os.path.join(out, "history.json"), history, indent=None)
            common.save_tree(latest, host_carry, {**meta, "round": json.dumps(done_rounds)})
        h = history[-1]
        ev = np.nanmean(h["eval_success"]) if not np.all(np.isnan(h["eval_success"])) else float("nan")
        _progress(f"phase 2: frames {int(h['frames'][0])}/{cfg.rounds * cfg.episode_frames}  "
                  f"{reward_name} return {np.mean(h['episode_return']):.3f}  offset {np.mean(h['mean_abs_offset']):.3f}  "
                  f"eval success {ev:.2f}  [{time.time() - t0:.0f} s]")
    timing["online"] = time.time() - t0 - compile_time
    timing["online_compile"] = compile_time
    if cfg.rounds:
        host_carry = unpad(carry)
        if primary:
            common.save_tree(os.path.join(ckpt_dir, "final"), host_carry, {**meta, "round": json.dumps(done_rounds)})
        print(file=sys.stderr)

    # Final deterministic evaluation, all placements in parallel, every seed.
    t0 = time.time()
    actor = acting_params(carry.agent) if online else None
    ev = unpad(compiled(key, eval_tag, final_eval, ctx, actor, placements)(ctx, actor, placements))
    timing["final_eval"] = time.time() - t0
    timing["total"] = time.time() - t_start
    per_seed = ev["success"].mean(1)
    mean, lo, hi = common.bootstrap_ci(per_seed)
    results = {"task": args.task, "method": args.method, "recipe": args.recipe, "reward": reward_name, "seeds": seeds,
               "eval_placements": "fixed" if eval_placements is None else os.path.abspath(args.eval_placements),
               "n_placements": int(len(placements)),
               "success_per_seed": per_seed.tolist(), "success_mean": mean, "success_ci95": [lo, hi],
               "success_per_placement": ev["success"].mean(0).tolist(),
               "reward_check": {k: rc_summary[k] for k in ("pairwise_accuracy_mean", "spearman_mean")},
               "timing_s": timing, "machine": common.machine()}
    results["devices"] = {"count": mesh.size, "processes": jax.process_count(), "platform": mesh.devices.flat[0].platform}
    if not primary:
        return results
    name = "metrics" if eval_placements is None else "metrics_" + os.path.splitext(os.path.basename(args.eval_placements))[0]
    write_json(os.path.join(out, name + ".json"), results)
    with open(os.path.join(out, name + ".csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["seed", "success"] + [f"placement_{i}" for i in range(len(placements))])
        for i, s in enumerate(seeds):
            w.writerow([s, per_seed[i]] + ev["success"][i].tolist())
        w.writerow(["mean", mean] + ev["success"].mean(0).tolist())
        w.writerow(["ci95", f"{lo:.3f}..{hi:.3f}"])
    if history:
        with open(os.path.join(out, "history.csv"), "w", newline="") as f:
            w = csv.writer(f)
            keys_ = [k for k in history[0] if k != "eval_success_per_placement"]
            w.writerow(["round", "seed"] + keys_)
            for r, h in enumerate(history):
                for i, s in enumerate(seeds):
                    w.writerow([r, s] + [h[k][i] for k in keys_])
    if not args.no_media:
        _progress("writing figures and GIFs ...")
        plots.write_all(out, history, placements, ev, env, name, cfg.method)
        sys.stderr.write("\r" + " " * _progress_width() + "\r")
    print(f"{args.method} on {args.task}: success {mean:.2f} (95% CI {lo:.2f}..{hi:.2f}) over "
          f"{len(seeds)} seeds x {len(placements)} placements")
    opened = [f for f in (f"{name}.json", "learning_curve.png", f"placements_{name}.png", "reward_check.png")
              if os.path.exists(os.path.join(out, f))]
    print(f"outputs in {out}: " + ", ".join(opened))
    return results
