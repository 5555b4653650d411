"""`make bench`: side-by-side timings against the references, written to BENCHMARKS.md and JSON.

Every figure is a ratio against its reference measured in the same run (median of
several repetitions, with min and max).  `--quick` runs everything at a small size
(exercised by the test suite so the harness cannot rot); `--e2e` adds FISH end to end.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import subprocess
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".jax_cache")))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


def timed(fn, reps: int, warmup: int = 1) -> dict:
    """Median/min/max seconds of `fn()` (which must block until its result is ready)."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return {"median": float(np.median(ts)), "min": float(np.min(ts)), "max": float(np.max(ts)), "reps": reps}


def _per(t: dict, n: int, unit: float = 1e3) -> dict:
    return {k: (v / n * unit if k != "reps" else v) for k, v in t.items()}


def random_peg_datas(env, n, seed=0):
    """`n` MuJoCo C states of peg-in-cup: joints uniform in their ranges, the cup within 8 cm."""
    import mujoco
    rng = np.random.default_rng(seed)
    m = env.mj_model
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    out = []
    for _ in range(n):
        d = mujoco.MjData(m)
        d.qpos[:] = rng.uniform(lo, hi)
        d.mocap_pos[0, :2] = rng.uniform(-0.08, 0.08, 2)
        mujoco.mj_forward(m, d)
        out.append(d)
    return out


def _mujoco_renderer(model, size):
    import mujoco
    try:
        return mujoco.Renderer(model, size, size), None
    except Exception as e:
        return None, f"{type(e).__name__}: {e}"


def expert_datas(env, n, seed=0):
    """`n` MuJoCo C states along the scripted expert's episodes at sampled placements (a
    moving camera's views as a run sees them)."""
    import mujoco
    m = env.mj_model
    placements = env.sample_placements(jax.random.PRNGKey(seed), -(-n // (env.episode_length + 1)))
    states, _ = jax.jit(jax.vmap(lambda p: env.rollout(env.expert_action, p)))(placements)
    qpos = np.asarray(states.data.qpos).reshape(-1, m.nq)[:n]
    mocap = np.asarray(states.data.mocap_pos).reshape(-1, m.nmocap, 3)[:n] if m.nmocap else None
    out = []
    for i, q in enumerate(qpos):
        d = mujoco.MjData(m)
        d.qpos[:] = q
        if mocap is not None:
            d.mocap_pos[:] = mocap[i]
        mujoco.mj_forward(m, d)
        out.append(d)
    return out


RENDER_TASKS = ("peg_in_cup", "light_switch")  # a fixed camera, and the egocentric camera in the gripper


def render_key(task: str) -> str:
    """The results' key of a scene's renderer cost: "render" for peg-in-cup, "render_<task>" for the others."""
    return "render" if task == RENDER_TASKS[0] else f"render_{task}"


def bench_render(quick: bool, task: str = "peg_in_cup") -> dict:
    import envs
    from envs import render as R
    from mujoco import mjx
    env = envs.make(task)
    size, reps = 84, (3 if quick else 10)
    batches = (1, 16) if quick else (1, 16, 64, 256)
    datas = random_peg_datas(env, max(batches)) if task == "peg_in_cup" else expert_datas(env, max(batches))
    res = {"scene": task, "camera": env.camera, "size": size, "jax_ms_per_frame": {}}
    ren, err = _mujoco_renderer(env.mj_model, size)
    if ren is not None:
        def mj():
            for d in datas[:16]:
                ren.update_scene(d, camera=env.camera)
                ren.render()
        res["mujoco_ms_per_frame"] = _per(timed(mj, reps), 16)
        ren.close()
    else:
        res["mujoco_skipped"] = err
    mm = env.mjx_model
    for b in batches:
        batch = jax.tree.map(lambda *x: jnp.stack(x), *[mjx.put_data(env.mj_model, d) for d in datas[:b]])
        f = jax.jit(jax.vmap(lambda d: R.render(mm, d, env.camera_id, size, size)))
        f(batch).block_until_ready()
        res["jax_ms_per_frame"][str(b)] = _per(timed(lambda: f(batch).block_until_ready(), reps), b)
    if "mujoco_ms_per_frame" in res:
        ref = res["mujoco_ms_per_frame"]["median"]
        res["speedup_vs_mujoco"] = {b: ref / v["median"] for b, v in res["jax_ms_per_frame"].items()}
    return res


ENV_TASKS = ("peg_in_cup", "key_insertion", "bagel_flip", "cube_flip", "bottle_cap", "bill_pick", "light_switch",
             "drawer_open", "door_open")  # the scenes whose step cost is measured
BENCH_ACTION = np.array([0.3, -0.2, -0.5, 0.1])  # repeated to the action size, every step


def env_key(task: str) -> str:
    """The results' key of a task's step cost: "env" for peg-in-cup, "env_<task>" for the others."""
    return "env" if task == ENV_TASKS[0] else f"env_{task}"


def bench_env(quick: bool, task: str = "peg_in_cup") -> dict:
    import mujoco
    import envs
    env = envs.make(task)
    reps = 2 if quick else 5
    batches = (4,) if quick else (1, 4, 16, 64, 256)  # quick: one compile, the harness only
    res = {"task": task, "substeps": env.task.substeps, "jax_ms_per_env_step": {}}
    steps = 5
    ren, err = _mujoco_renderer(env.mj_model, env.image_size)
    m = env.mj_model
    if ren is not None:
        d = mujoco.MjData(m)
        a = np.resize(BENCH_ACTION, env.action_size)
        lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]

        def c_loop():
            for _ in range(steps):
                d.ctrl[:] = np.clip(d.ctrl + env.task.step_size * a, lo, hi)
                for _ in range(env.task.substeps):
                    mujoco.mj_step(m, d)
                ren.update_scene(d, camera=env.camera)
                ren.render()
        res["mujoco_c_ms_per_env_step"] = _per(timed(c_loop, reps), steps)
        ren.close()
    else:
        res["mujoco_skipped"] = err
    for b in batches:
        placements = env.sample_placements(jax.random.PRNGKey(0), b)
        states = jax.jit(jax.vmap(env.reset, in_axes=(None, 0)))(jax.random.PRNGKey(0), placements)
        acts = jnp.tile(jnp.asarray(np.resize(BENCH_ACTION, env.action_size)), (b, 1))

        @jax.jit
        def run(s):
            return jax.lax.scan(lambda s, _: (jax.vmap(env.step)(s, acts), None), s, None, length=steps)[0]

        run(states).obs.block_until_ready()
        res["jax_ms_per_env_step"][str(b)] = _per(timed(lambda: run(states).obs.block_until_ready(), reps), b * steps)
    if "mujoco_c_ms_per_env_step" in res:
        ref = res["mujoco_c_ms_per_env_step"]["median"]
        res["speedup_vs_c_loop"] = {b: ref / v["median"] for b, v in res["jax_ms_per_env_step"].items()}
    return res


def bench_ot(quick: bool) -> dict:
    from fish_jax.ot import cosine_cost, ot_rewards
    try:
        import ot as pot
    except ImportError as e:
        pot = None
        err = str(e)
    n_ep, n_demo, d = (8, 3, 512) if quick else (64, 3, 512)
    lengths = (25,) if quick else (25, 100, 400)
    reps = 2 if quick else 5
    rng = np.random.default_rng(0)
    res = {"episodes": n_ep, "demos": n_demo, "dim": d, "epsilon": 0.01, "iters": 100, "by_T": {}}
    for t in lengths:
        x = rng.normal(size=(n_ep, t, d)).astype(np.float32)
        y = rng.normal(size=(n_demo, t, d)).astype(np.float32)
        xj, yj = jnp.asarray(x), jnp.asarray(y)
        f = jax.jit(jax.vmap(lambda a: ot_rewards(a, yj)))
        row = {"jax_ms_per_pair": _per(timed(lambda: jax.block_until_ready(f(xj)), reps), n_ep * n_demo)}
        f_ott = jax.jit(jax.vmap(lambda a: ot_rewards(a, yj, solver="ott")))
        row["ott_solver_ms_per_pair"] = _per(timed(lambda: jax.block_until_ready(f_ott(xj)), reps), n_ep * n_demo)
        if pot is not None:
            costs = np.asarray(jax.vmap(lambda a: cosine_cost(a, yj))(xj), np.float64)
            n_pot = min(n_ep, 8 if t >= 400 else n_ep)
            ua, ub = np.full(t, 1 / t), np.full(t, 1 / t)

            def run_pot():
                for i in range(n_pot):
                    for j in range(n_demo):
                        p = pot.sinkhorn(ua, ub, costs[i, j], reg=0.01, numItermax=100, stopThr=0.0)
                        -(p * costs[i, j]).sum(1)
            row["pot_ms_per_pair"] = _per(timed(run_pot, max(1, reps // 2)), n_pot * n_demo)
            row["speedup_vs_pot"] = row["pot_ms_per_pair"]["median"] / row["jax_ms_per_pair"]["median"]
        else:
            row["pot_skipped"] = err
        res["by_T"][str(t)] = row
    return res


def bench_encoder(quick: bool) -> dict:
    try:
        from experiments.benchmarks.bench_encoder import bench_encoder as be
    except ImportError as e:
        return {"skipped": f"encoder bench unavailable: {e}"}
    from experiments.benchmarks.bench_encoder import matmul_peak_gflops
    reps = 2 if quick else 10
    peak = matmul_peak_gflops(n=256 if quick else 2048, reps=reps)
    res = be(batch=8 if quick else 64, reps=reps, quick=quick, peak=peak)
    if not quick:  # the recipes' bc_batch too (the quick run, a harness check, times one batch)
        res["at_bc_batch"] = be(batch=32, reps=reps, quick=quick, peak=peak)
    return res


def _cli_config(env, quick: bool, **fields):
    """The CLI's default config (the fish recipe) for `env` with `fields` replaced; `quick`
    shrinks the networks and their batch."""
    from experiments import common
    from fish_jax.recipes import make_config
    cfg = make_config("fish", common.task_facts(env))
    dcfg = cfg.ddpg
    return cfg.replace(**fields, ddpg=dcfg.replace(hidden=64 if quick else dcfg.hidden,
                                                   batch_size=64 if quick else dcfg.batch_size))


def bench_seeds(quick: bool) -> dict:
    """The online training program for S seeds vmapped vs S runs one after another (compile apart)."""
    from concurrent.futures import ThreadPoolExecutor

    import envs
    from experiments import common
    from fish_jax.train import make_train
    env = envs.make("peg_in_cup", image_size=84)
    demos = common.get_demos(env)
    p_envs = 4
    # Two rounds: the seed frames, then one round of updates with the CLI's recipe;
    # evaluation once, at the end.  Small enough that the 26 seed-runs at S = 1, 4, 8
    # and their compiles keep `make bench` near its 15-minute budget.
    frames = env.episode_length * p_envs * 2
    cfg = _cli_config(env, quick, frames=frames, parallel_envs=p_envs, seed_frames=env.episode_length * p_envs,
                      bc_steps=0, bc_batch=8, eval_every=2)
    program = make_train(common.env_fns(env), common.as_train_demos(demos), cfg)
    n_rounds = cfg.for_env(common.env_fns(env)).rounds
    bc1 = jax.jit(program.pretrain)(jax.random.PRNGKey(0))[0]
    res = {"frames_per_seed": frames, "parallel_envs": p_envs, "ddpg_hidden": cfg.ddpg.hidden,
           "updates_per_seed": (frames - cfg.seed_frames) // cfg.frames_per_update,
           "note": "online phase only (BC excluded)", "by_S": {}}
    run = lambda k, bc: program.rounds(*program.init(k, bc), n_rounds)[1]["episode_return"]
    sizes = (2,) if quick else (1, 4, 8)
    inputs = {s: (jax.random.split(jax.random.PRNGKey(1), s), jax.tree.map(lambda x: jnp.stack([x] * s), bc1))
              for s in sizes}

    def compile_timed(fn, *args):
        tc = time.perf_counter()
        c = jax.jit(fn).lower(*args).compile()
        return c, time.perf_counter() - tc

    # XLA compiles outside the GIL: two at a time use both cores (not counted either way).
    with ThreadPoolExecutor(2) as pool:
        single = pool.submit(compile_timed, run, jax.random.PRNGKey(0), bc1)
        many = {s: pool.submit(compile_timed, jax.vmap(run), *inputs[s]) for s in sizes}
        one_c, res["compile_single_s"] = single.result()
        many = {s: f.result() for s, f in many.items()}
    for s in sizes:
        keys, bcs = inputs[s]
        many_c, compile_s = many[s]
        t_v = timed(lambda: jax.block_until_ready(many_c(keys, bcs)), 1, warmup=0)
        t_s = timed(lambda: [jax.block_until_ready(one_c(k, bc1)) for k in keys], 1, warmup=0)
        row = {"vmapped_s": t_v, "sequential_s": t_s, "compile_vmapped_s": compile_s,
               "ratio_vmapped_over_sequential": t_v["median"] / t_s["median"]}
        # The same seeds as two groups at once, one thread each (phase 1's scheme): what a
        # second core, which one program leaves mostly idle, adds.  Reuses a compiled program.
        half = s // 2
        if s % 2 == 0 and (half in many or half == 1):
            group = many[half][0] if half in many else (lambda k, b: one_c(k[0], jax.tree.map(lambda x: x[0], b)))
            halves = [(keys[i * half:(i + 1) * half], jax.tree.map(lambda x: x[i * half:(i + 1) * half], bcs))
                      for i in range(2)]
            with ThreadPoolExecutor(2) as pool:
                t_g = timed(lambda: list(pool.map(lambda a: jax.block_until_ready(group(*a)), halves)), 1, warmup=0)
            row.update(two_groups_on_threads_s=t_g, group_size=half,
                       ratio_two_groups_over_sequential=t_g["median"] / t_s["median"])
        res["by_S"][str(s)] = row
    return res


def bench_devices(quick: bool) -> dict:
    """8 seeds' phase-1 steps and online rounds on one device, two host devices and two
    threads (experiments.benchmarks.bench_devices, in a process with a host device per core)."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    root = os.path.join(os.path.dirname(__file__), "..", "..")
    r = subprocess.run([sys.executable, "-m", "experiments.benchmarks.bench_devices"] + (["--quick"] if quick else []),
                       cwd=root, env=env, capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(f"bench_devices failed: {r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _scanned_updates(update, n: int):
    """jit of `n` scanned `update(agent, (sample key, update key)) -> agent` from a key, reduced
    to a sum over the actor's and critic's parameters (or XLA drops the updates as dead code)."""
    def run(agent, key):
        step = lambda a, k: (update(a, jax.random.split(k)), None)
        out = jax.lax.scan(step, agent, jax.random.split(key, n))[0]
        return sum(jnp.sum(x) for x in jax.tree.leaves((out.actor, out.critic)))
    return jax.jit(run)


def bench_round(quick: bool) -> dict:
    """Where one online round's time goes (one seed, the CLI's recipe and sizes): each piece jitted apart."""
    import envs
    from experiments import common
    from fish_jax import ddpg
    from fish_jax.bc import BCPolicy
    from fish_jax.ot import ot_rewards
    from fish_jax.replay import replay_add, replay_init, replay_sample
    from fish_jax.train import bc_policy, make_ot_view, make_train, scale_action_tiles
    env = envs.make("peg_in_cup")
    demos = common.get_demos(env)
    fns = common.env_fns(env)
    cfg = _cli_config(env, quick, bc_steps=0, bc_batch=8, parallel_envs=4 if quick else 10).for_env(fns)
    program = make_train(fns, common.as_train_demos(demos), cfg)
    P, T, A = cfg.parallel_envs, env.episode_length, env.action_size
    n_upd = cfg.episode_frames // cfg.frames_per_update
    reps = 2 if quick else 5
    bc = jax.jit(program.pretrain)(jax.random.PRNGKey(0))[0]
    carry, ctx = jax.jit(program.init)(jax.random.PRNGKey(1), bc)
    D = ctx.demo_feats.shape[-1]  # z, what the OT reward's view reads
    F = carry.replay.feats.shape[-1]  # what the actor and critic see (2D with the deviation view)
    dcfg = scale_action_tiles(cfg.ddpg, F)  # as make_train does
    placements = env.sample_placements(jax.random.PRNGKey(2), P)
    res = {"parallel_envs": P, "episode_length": T, "updates_per_round": n_upd, "ms": {}}

    # One compiled program for the round's rollout and the evaluation: the eval set is cut
    # or tiled to P placements (P = 10, the eval set's size, at the default sizes).
    rollout = jax.jit(lambda c, a, p: program.evaluate(c, a, p)["success"])
    res["ms"]["rollout (physics + render + encode + base + actor)"] = _per(
        timed(lambda: jax.block_until_ready(rollout(ctx, carry.agent.actor, placements)), reps), 1)
    frames = jnp.zeros((P * (T + 1), env.image_size, env.image_size, 3), jnp.uint8)
    model = bc_policy(cfg, A)
    enc = jax.jit(lambda f: model.apply(bc, f, method=BCPolicy.encode))
    res["ms"]["encode P x (T+1) frames (inside the rollout)"] = _per(
        timed(lambda: jax.block_until_ready(enc(frames)), reps), 1)
    feats = jax.random.normal(jax.random.PRNGKey(3), (P, T + 1, D))
    view = make_ot_view(cfg, ctx.roles)  # as the training round does
    ot = jax.jit(jax.vmap(lambda z: ot_rewards(view(z), view(ctx.demo_feats), cost=cfg.ot_cost,
                                               epsilon=cfg.ot_epsilon)[0]))
    res["ms"]["OT rewards, P episodes"] = _per(timed(lambda: jax.block_until_ready(ot(feats)), reps), 1)
    agent_feats = jax.random.normal(jax.random.PRNGKey(5), (P, T + 1, F))
    buf = replay_add(replay_init(P, T, F, A), agent_feats, jnp.zeros((P, T + 1, A)), jnp.zeros((P, T, A)),
                     jnp.zeros((P, T)))
    mask = jnp.asarray(env.guide_mask, jnp.float32)

    upd = _scanned_updates(lambda a, ks: ddpg.update(
        dcfg, a, replay_sample(buf, ks[0], dcfg.batch_size, dcfg.n_step, dcfg.gamma), mask, ks[1])[0], n_upd)
    res["ms"][f"{n_upd} DDPG updates (batch {dcfg.batch_size}, width {dcfg.hidden})"] = _per(
        timed(lambda: jax.block_until_ready(upd(carry.agent, jax.random.PRNGKey(4))), reps), 1)
    eval_p = jnp.resize(jnp.asarray(env.eval_placements), (P, env.eval_placements.shape[1]))
    res["ms"][f"evaluation ({P} of the eval placements)"] = _per(
        timed(lambda: jax.block_until_ready(rollout(ctx, carry.agent.actor, eval_p)), reps), 1)
    return res


def bench_rot(quick: bool) -> dict:
    """ROT's update (fish_jax.rot: the encoder's forward and backward on the replay's frames)
    at its batch and the authors', beside FISH's update on features and FISH's with the
    encoder fine-tuned online; peg-in-cup, the CLI's recipe."""
    import envs
    from experiments import common
    from fish_jax import ddpg, rot
    from fish_jax.replay import replay_add, replay_init, replay_sample
    from fish_jax.encoder import random_shift
    from fish_jax.train import bc_policy, scale_action_tiles
    env = envs.make("peg_in_cup")
    cfg = _cli_config(env, quick, bc_steps=0, bc_batch=8)
    T, A, H = env.episode_length, env.action_size, env.image_size
    model = bc_policy(cfg, A)
    frames = jax.random.randint(jax.random.PRNGKey(0), (4, T + 1, H, H, 3), 0, 256).astype(jnp.uint8)
    params = model.init(jax.random.PRNGKey(1), frames[0, :1], method=model.all_heads)
    D = model.apply(params, frames[0, :1], method=model.encode).shape[-1]
    buf = replay_add(replay_init(4, T, D, A, frame_shape=(H, H, 3)), jnp.zeros((4, T + 1, D)),
                     jnp.zeros((4, T + 1, A)), jnp.zeros((4, T, A)), jnp.zeros((4, T)), frames)
    n_upd, reps = (2, 2) if quick else (10, 3)
    res = {"updates_timed": n_upd, "ms_per_update": {}}
    for batch in ((8,) if quick else (cfg.rot_batch, 256)):
        rcfg = rot.RotConfig(ddpg=scale_action_tiles(cfg.ddpg, D).replace(batch_size=batch), pad=cfg.bc_pad)
        agent = rot.agent_init(jax.random.PRNGKey(2), rcfg, model, params, D, D)
        demo_obs, demo_act = frames[0, jnp.arange(batch) % T], jnp.zeros((batch, A))  # the BC term's pairs

        upd = _scanned_updates(lambda a, ks, rcfg=rcfg, batch=batch, demo_obs=demo_obs: rot.update(
            rcfg, model, a, replay_sample(buf, ks[0], batch, 3, 0.99), demo_obs, demo_act, ks[1])[0], n_upd)
        res["ms_per_update"][f"ROT, batch {batch}"] = _per(
            timed(lambda: jax.block_until_ready(upd(agent, jax.random.PRNGKey(3))), reps), n_upd)
    F = 2 * D  # FISH's agent sees the deviation view, twice z
    dcfg = scale_action_tiles(cfg.ddpg, F)
    fbuf = replay_add(replay_init(4, T, F, A), jnp.zeros((4, T + 1, F)), jnp.zeros((4, T + 1, A)),
                      jnp.zeros((4, T, A)), jnp.zeros((4, T)))
    mask = jnp.asarray(env.guide_mask, jnp.float32)

    fupd = _scanned_updates(lambda a, ks: ddpg.update(
        dcfg, a, replay_sample(fbuf, ks[0], dcfg.batch_size, 3, 0.99), mask, ks[1])[0], n_upd)
    fagent = ddpg.agent_init(jax.random.PRNGKey(4), dcfg, F, A)
    res["ms_per_update"][f"FISH, batch {dcfg.batch_size} (features)"] = _per(
        timed(lambda: jax.block_until_ready(fupd(fagent, jax.random.PRNGKey(5))), reps), n_upd)
    # FISH with the encoder fine-tuned online (finetune_encoder): its batch's frames re-encoded
    # (the agent's view here is z beside itself, the deviation view's width and its cost)
    tb = 8 if quick else cfg.finetune_batch
    view = lambda enc, nxt, k, b: jnp.tile(rot.encode(model, enc, random_shift(k, b.next_obs if nxt else b.obs,
                                                                                 cfg.bc_pad)), 2)

    def tuned(a, ks):
        b = replay_sample(buf, ks[0], tb, 3, 0.99)
        return ddpg.update(dcfg, a, b, mask, ks[1], lambda enc, nxt, k: view(enc, nxt, k, b))[0]

    tupd = _scanned_updates(tuned, n_upd)
    tagent = ddpg.agent_init(jax.random.PRNGKey(4), dcfg, F, A, encoder=params["params"]["encoder"])
    res["ms_per_update"][f"FISH, encoder fine-tuned, batch {tb}"] = _per(
        timed(lambda: jax.block_until_ready(tupd(tagent, jax.random.PRNGKey(5))), reps), n_upd)
    return res


def machine_info() -> dict:
    info = {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count(),
            "jax": jax.__version__}
    try:
        import mujoco
        info["mujoco"] = mujoco.__version__
    except Exception:
        pass
    try:
        cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        info["cpu"] = next((l.split(":", 1)[1].strip() for l in cpu.splitlines() if l.startswith("Model name")), "?")
    except Exception:
        pass
    return info


GOALS = """Goals: rendering >= 25x MuJoCo's renderer batched; environment pipeline >= 2x the C loop at batch 64;
OT >= 30x POT at T = 25; encoder at least parity with PyTorch both ways; 8 vmapped seeds <= 0.5x 8 sequential;
end to end <= 30 minutes."""


NOTES_MARKER = "<!-- hand-written notes below: `make bench` keeps them -->"


def goal_status(results: dict) -> list[str]:
    """One line per goal: met or not, with the number measured in this run."""
    out = []
    verdict = lambda ok: "**met**" if ok else "**not met**"
    for task in RENDER_TASKS:
        r = results.get(render_key(task))
        if r and "speedup_vs_mujoco" in r:
            best = max((v, b) for b, v in r["speedup_vs_mujoco"].items() if b != "1")
            out.append(f"- Rendering ({task}'s {r['camera']}) >= 25x MuJoCo's renderer batched: "
                       f"{verdict(best[0] >= 25)}: {best[0]:.1f}x at best (batch {best[1]}).")
    for task in ENV_TASKS:
        e = results.get(env_key(task))
        if e and "64" in e.get("speedup_vs_c_loop", {}):
            v = e["speedup_vs_c_loop"]["64"]
            out.append(f"- Environment pipeline ({task}) >= 2x the C loop at batch 64: {verdict(v >= 2)}: {v:.1f}x.")
    o = results.get("ot")
    if o and "speedup_vs_pot" in o["by_T"].get("25", {}):
        v = o["by_T"]["25"]["speedup_vs_pot"]
        out.append(f"- OT >= 30x POT at T = 25: {verdict(v >= 30)}: {v:.1f}x.")
    c = results.get("encoder")
    if c and "torch_over_jax_fast_fwd" in c:
        f, fb = c["torch_over_jax_fast_fwd"], c["torch_over_jax_fast_fwd_bwd"]
        out.append(f"- Encoder at least at parity with PyTorch both ways: {verdict(f >= 1 and fb >= 1)}: "
                   f"PyTorch time / JAX time {f:.2f} forward, {fb:.2f} forward + backward.")
    dv = results.get("devices")
    if dv and "ratio_two_devices" in dv.get("phase1", {}) and "ratio_two_devices" in dv.get("online", {}) and dv["seeds"] == 8:
        a, b = dv["phase1"]["ratio_two_devices"], dv["online"]["ratio_two_devices"]
        out.append(f"- 8 seeds on 2 host devices <= 0.6x one device: {verdict(a <= 0.6 and b <= 0.6)}: "
                   f"phase 1 {a:.2f}x, online rounds {b:.2f}x (two threads: {dv['phase1']['ratio_two_threads']:.2f}x, "
                   f"{dv['online']['ratio_two_threads']:.2f}x).")
    sd = results.get("seeds")
    if sd and "8" in sd["by_S"]:
        v = sd["by_S"]["8"]["ratio_vmapped_over_sequential"]
        row = sd["by_S"]["8"]
        two = (f" (as two vmapped groups of {row['group_size']} on two threads: "
               f"{row['ratio_two_groups_over_sequential']:.2f}x)" if "group_size" in row else "")
        out.append(f"- 8 vmapped seeds <= 0.5x the time of 8 sequential: {verdict(v <= 0.5)}: {v:.2f}x{two}.")
    return out


def markdown(results: dict, notes: str = "") -> str:
    L = ["# Benchmarks", "", f"Generated by `make bench` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
         "Each ratio is measured side by side in the same run; times are medians (min..max) over repetitions.", "",
         "Machine: " + ", ".join(f"{k} {v}" for k, v in results["machine"].items()), "", GOALS, ""]
    fmt = lambda t: f"{t['median']:.3g} ({t['min']:.3g}..{t['max']:.3g})"
    for task in RENDER_TASKS:
        r = results.get(render_key(task))
        if not r:
            continue
        L += [f"## Renderer (84x84, {task}'s camera `{r['camera']}`), ms per frame", "",
              "| batch | JAX | speedup vs MuJoCo |", "|---|---|---|"]
        for b, t in r["jax_ms_per_frame"].items():
            L.append(f"| {b} | {fmt(t)} | {r.get('speedup_vs_mujoco', {}).get(b, float('nan')):.1f}x |")
        L += ["", f"MuJoCo renderer: {fmt(r['mujoco_ms_per_frame']) if 'mujoco_ms_per_frame' in r else r.get('mujoco_skipped')} ms per frame.", ""]
    for task in ENV_TASKS:
        e = results.get(env_key(task))
        if not e:
            continue
        L += [f"## Environment pipeline, {task} (physics substeps + render), ms per env-step", "",
              "| batch | JAX (MJX + renderer) | speedup vs C loop |", "|---|---|---|"]
        for b, t in e["jax_ms_per_env_step"].items():
            L.append(f"| {b} | {fmt(t)} | {e.get('speedup_vs_c_loop', {}).get(b, float('nan')):.2f}x |")
        L += ["", f"MuJoCo C (`mj_step` x {e['substeps']} + renderer, Python loop): "
              f"{fmt(e['mujoco_c_ms_per_env_step']) if 'mujoco_c_ms_per_env_step' in e else e.get('mujoco_skipped')} ms per env-step.", ""]
    o = results.get("ot")
    if o:
        L += [f"## OT rewards ({o['episodes']} episodes x {o['demos']} demos, D = {o['dim']}), ms per pair", "",
              "| T | fish_jax.ot (scaling) | fish_jax.ot (ott-jax solver) | POT | speedup vs POT |",
              "|---|---|---|---|---|"]
        for t, row in o["by_T"].items():
            pot_t = fmt(row["pot_ms_per_pair"]) if "pot_ms_per_pair" in row else "skipped"
            ott_t = fmt(row["ott_solver_ms_per_pair"]) if "ott_solver_ms_per_pair" in row else "-"
            L.append(f"| {t} | {fmt(row['jax_ms_per_pair'])} | {ott_t} | {pot_t} | "
                     f"{row.get('speedup_vs_pot', float('nan')):.1f}x |")
        L.append("")
    c = results.get("encoder")
    if c:
        L += [f"## Encoder (batch {c.get('batch', 64)}, 84x84x3), ms per batch", "",
              "| pass | JAX fast path | JAX nn.Conv | PyTorch | PyTorch / JAX fast (>= 1: JAX faster) |",
              "|---|---|---|---|---|"]
        for k, name in (("fwd", "forward"), ("fwd_bwd", "forward + backward")):
            torch_t = fmt(c["torch"][k]) if isinstance(c.get("torch"), dict) and k in c["torch"] else "skipped"
            ratio = c.get(f"torch_over_jax_fast_{k}")
            L.append(f"| {name} | {fmt(c['jax_fast'][k])} | {fmt(c['jax_conv'][k])} | {torch_t} | "
                     f"{'-' if ratio is None else f'{ratio:.2f}'} |")
        if "carried_over" in c:
            L.append(f"\n({c['carried_over']}.)")
        L.append("")
        if "roofline" in c:
            pk = c["roofline"]["peak_gflops"]
            fl = c["roofline"]["flops_per_image"]
            L += ["### Roofline: achieved GFLOP/s and fraction of the measured peak", "",
                  f"Measured peak: {pk['peak']:.1f} GFLOP/s ({pk['n']}x{pk['n']} float32 matmul on every core; "
                  + ", ".join(f"{k} {pk[k]:.1f}" for k in ("jax", "torch") if k in pk) + "). "
                  f"The encoder's FLOPs per image from its layer shapes: {fl['fwd'] / 1e6:.1f} M forward, "
                  f"{fl['fwd_bwd'] / 1e6:.1f} M forward + backward (layers: "
                  + ", ".join(f"{x / 1e6:.1f}" for x in fl["layers"]) + " M).", "",
                  "| batch | pass | JAX fast path | JAX nn.Conv | PyTorch |", "|---|---|---|---|---|"]
            for run in (c.get("at_bc_batch"), c):
                if not run or "roofline" not in run:
                    continue
                for k, name in (("fwd", "forward"), ("fwd_bwd", "forward + backward")):
                    cells = [f"{run['roofline'][i][k]['gflops']:.1f} ({100 * run['roofline'][i][k]['of_peak']:.0f}%)"
                             if i in run["roofline"] else "skipped" for i in ("jax_fast", "jax_conv", "torch")]
                    L.append(f"| {run['batch']} | {name} | " + " | ".join(cells) + " |")
            L.append("")
    s = results.get("seeds")
    if s:
        detail = (f", P = {s['parallel_envs']}, {s['updates_per_seed']} updates at width {s['ddpg_hidden']}"
                  if "updates_per_seed" in s else "")
        L += [f"## Seeds: online program, {s['frames_per_seed']} frames per seed{detail} ({s['note']})", "",
              "| S | vmapped s | sequential s | ratio | two groups on two threads s | ratio |",
              "|---|---|---|---|---|---|"]
        for k, row in s["by_S"].items():
            two = (f"{row['two_groups_on_threads_s']['median']:.2f} (of {row['group_size']}) | "
                   f"{row['ratio_two_groups_over_sequential']:.2f}" if "two_groups_on_threads_s" in row else "- | -")
            L.append(f"| {k} | {row['vmapped_s']['median']:.2f} | {row['sequential_s']['median']:.2f} | "
                     f"{row['ratio_vmapped_over_sequential']:.2f} | {two} |")
        L += ["", f"Compile (single seed): {s['compile_single_s']:.1f} s, not counted.", ""]
    dv = results.get("devices")
    if dv and "phase1" in dv:
        L += [f"## Seeds over devices: {dv['seeds']} seeds, {dv['cores']} cores (one host device each)", "",
              "| program | one device s | two host devices s | ratio | two threads s | ratio |", "|---|---|---|---|---|---|"]
        for part, label in (("phase1", f"phase 1, {dv['phase1']['bc_steps']} BC steps per seed"),
                            ("online", f"online, {dv['online'].get('rounds')} rounds per seed")):
            r = dv[part]
            if "skipped" in r or "ratio_two_devices" not in r:
                L.append(f"| {label} | {'skipped (' + r['skipped'] + ')' if 'skipped' in r else '-'} | "
                         f"{fmt(r['two_devices_s']) if 'two_devices_s' in r else '-'} | - | - | - |")
                continue
            L.append(f"| {label} | {fmt(r['one_device_s'])} | {fmt(r['two_devices_s'])} | {r['ratio_two_devices']:.2f} | "
                     f"{fmt(r['two_threads_s'])} | {r['ratio_two_threads']:.2f} |")
        if "bitwise_two_devices_vs_one" in dv["online"]:
            L += ["", f"Online results on two devices bitwise those on one: {dv['online']['bitwise_two_devices_vs_one']}."]
        L += ["", "Compiles not counted.", ""]
    ro = results.get("rot")
    if ro:
        L += [f"## ROT's update vs FISH's (its encoder fixed or fine-tuned), peg-in-cup, the fish recipe's encoder, ms per update "
              f"({ro['updates_timed']} updates per repetition)", "", "| update | ms |", "|---|---|"]
        L += [f"| {k} | {fmt(v)} |" for k, v in ro["ms_per_update"].items()]
        L.append("")
    rd = results.get("round")
    if rd:
        L += [f"## One online round, one seed (P = {rd['parallel_envs']}, T = {rd['episode_length']}), "
              "each piece jitted apart, ms", "", "| piece | ms |", "|---|---|"]
        L += [f"| {k} | {fmt(v)} |" for k, v in rd["ms"].items()]
        L.append("")
    status = goal_status(results)
    if status:
        L += ["## Goals, from this run's numbers", ""] + status + [""]
    return "\n".join(L) + "\n" + NOTES_MARKER + "\n" + notes


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m experiments.benchmarks.bench", description=__doc__)
    p.add_argument("--quick", action="store_true", help="small sizes (for the test suite)")
    p.add_argument("--only", default=None, help="comma list of: render,render_light_switch,env,env_key_insertion,env_bagel_flip,env_cube_flip,env_bottle_cap,env_bill_pick,env_light_switch,env_drawer_open,env_door_open,ot,encoder,seeds,devices,round,rot (writes "
                   "benchmarks_partial.json and BENCHMARKS_partial.md; the full run's files stay)")
    p.add_argument("--out", default=None, help="directory for the JSON and markdown (default: repo root)")
    p.add_argument("--e2e", action="store_true", help="FISH end to end (5 seeds) instead of 1-5")
    p.add_argument("--cache-dir", default=None, help="with --e2e: an absent or empty directory for the run's "
                   "phase-1 cache, kept afterwards (default: a temporary one)")
    args = p.parse_args(argv)
    root = os.path.join(os.path.dirname(__file__), "..", "..")
    out = args.out or root
    os.makedirs(out, exist_ok=True)
    if args.e2e:
        from experiments.run import main as run_main
        t0 = time.time()
        import contextlib
        import tempfile
        if args.cache_dir and os.path.isdir(args.cache_dir) and os.listdir(args.cache_dir):
            p.error(f"--cache-dir {args.cache_dir} is not empty: the end to end must build demos and BC itself")
        # end to end = demos and BC included: an empty cache, kept only when asked for
        with (contextlib.nullcontext(args.cache_dir) if args.cache_dir else tempfile.TemporaryDirectory()) as cache:
            res = run_main(["--out", os.path.join(out, "runs", "bench-e2e"), "--overwrite", "--cache-dir", cache])
        res["wall_s"] = time.time() - t0
        with open(os.path.join(out, "bench_e2e.json"), "w") as f:
            json.dump(res, f, indent=2)
        print(json.dumps(res["timing_s"], indent=1))
        return res
    names = [*map(render_key, RENDER_TASKS), *map(env_key, ENV_TASKS), "ot", "encoder", "seeds", "devices", "round", "rot"]
    if args.only:
        names = [n for n in args.only.split(",") if n]
    fns = {**{render_key(t): functools.partial(bench_render, task=t) for t in RENDER_TASKS}, "ot": bench_ot, "encoder": bench_encoder, "seeds": bench_seeds,
           "devices": bench_devices, "round": bench_round, "rot": bench_rot,
           **{env_key(t): functools.partial(bench_env, task=t) for t in ENV_TASKS}}
    results = {"machine": machine_info(), "quick": args.quick}
    # A partial run (--only) must not replace the full run's files: its own, printed too.
    tag = "_quick" if args.quick else ("_partial" if args.only else "")
    for n in names:
        t0 = time.time()
        print(f"[bench] {n} ...", file=sys.stderr, flush=True)
        results[n] = fns[n](args.quick)
        results[n]["bench_wall_s"] = time.time() - t0
        with open(os.path.join(out, f"benchmarks{tag}.json"), "w") as f:  # after each, so partial runs keep data
            json.dump(results, f, indent=2)
    md_path = os.path.join(out, f"BENCHMARKS{tag}.md")
    notes = ""
    if os.path.exists(md_path):
        with open(md_path) as f:
            old = f.read()
        notes = old.split(NOTES_MARKER, 1)[1].lstrip("\n") if NOTES_MARKER in old else ""
    text = markdown(results, notes)
    with open(md_path, "w") as f:
        f.write(text)
    print(text)
    return results


if __name__ == "__main__":
    main()
