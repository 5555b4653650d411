"""Seeds over one device, over two host devices, and on two threads (phase 1's former
scheme), side by side in one process with one host device per core. `make bench` runs
this in a subprocess (the host device count is fixed when JAX starts); prints JSON.
"""
from __future__ import annotations

import json
import sys
from concurrent.futures import ThreadPoolExecutor

from experiments import devices

devices._set_host_device_count(devices.cpu_cores())

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


def bench(quick: bool) -> dict:
    import envs
    from experiments import common
    from experiments.benchmarks.bench import _cli_config, timed
    from fish_jax.sharding import over_seeds, pad_seeds, padded_count, put_seeds, seed_mesh, to_host
    from fish_jax.train import make_train
    env = envs.make("peg_in_cup")
    demos = common.get_demos(env)
    fns = common.env_fns(env)
    n = 2 if quick else 8
    reps = 1 if quick else 2
    meshes = {"one_device": seed_mesh(jax.devices()[:1]), "two_devices": seed_mesh(jax.devices()[:2])}
    res = {"seeds": n, "devices": len(jax.devices()), "cores": devices.cpu_cores()}
    if len(jax.devices()) < 2:
        return {**res, "skipped": "one core: no second device"}

    # Phase 1: BC steps for n seeds, grouped as experiments.pipeline.phase1 groups them.
    bc_steps = 3 if quick else 40
    cfg = _cli_config(env, quick, bc_steps=bc_steps)
    program = make_train(fns, common.as_train_demos(demos), cfg)
    _, k_bc, _ = common.seed_keys(list(range(n)))
    row = {"bc_steps": bc_steps}
    if quick:  # the harness check: one program (the others' compiles cost minutes in the test suite)
        meshes = {"two_devices": meshes["two_devices"]}
    for name, mesh in meshes.items():
        group = jax.jit(over_seeds(lambda k: jax.lax.map(program.pretrain, k), mesh))
        groups = [put_seeds(pad_seeds(k_bc[i:i + mesh.size], mesh.size), mesh) for i in range(0, n, mesh.size)]
        group = group.lower(groups[0]).compile()
        row[name + "_s"] = timed(lambda: [to_host(group(g)) for g in groups], reps, warmup=0)
    res["phase1"] = row
    if quick:
        return {**res, "online": {"skipped": "--quick"}}
    one = jax.jit(program.pretrain).lower(k_bc[0]).compile()
    with ThreadPoolExecutor(2) as pool:  # two seeds at a time on two threads
        row["two_threads_s"] = timed(lambda: list(pool.map(lambda k: jax.block_until_ready(one(k)), k_bc)), reps, warmup=0)

    # Online rounds (the online program of `make bench`'s seeds section), n seeds.
    p_envs = 4
    cfg = _cli_config(env, quick, frames=env.episode_length * p_envs * 2, parallel_envs=p_envs,
                      seed_frames=env.episode_length * p_envs, bc_steps=0, bc_batch=8, eval_every=2)
    program = make_train(fns, common.as_train_demos(demos), cfg)
    n_rounds = cfg.for_env(fns).rounds
    bc1 = jax.jit(program.pretrain)(jax.random.PRNGKey(0))[0]
    keys = jax.random.split(jax.random.PRNGKey(1), n)
    bcs = jax.tree.map(lambda x: jnp.stack([x] * n), bc1)
    run = lambda k, bc: program.rounds(*program.init(k, bc), n_rounds)[1]["episode_return"]
    row = {"rounds": n_rounds, "frames_per_seed": cfg.frames}
    outs = {}
    for name, mesh in meshes.items():
        args = put_seeds(pad_seeds((keys, bcs), padded_count(n, mesh)), mesh)
        f = jax.jit(over_seeds(jax.vmap(run), mesh)).lower(*args).compile()
        row[name + "_s"] = timed(lambda: outs.__setitem__(name, to_host(f(*args))), reps, warmup=0)
    half = n // 2
    g = jax.jit(jax.vmap(run)).lower(keys[:half], jax.tree.map(lambda x: x[:half], bcs)).compile()
    halves = [(keys[i * half:(i + 1) * half], jax.tree.map(lambda x: x[i * half:(i + 1) * half], bcs)) for i in range(2)]
    with ThreadPoolExecutor(2) as pool:  # two vmapped groups of n/2 on two threads
        row["two_threads_s"] = timed(lambda: list(pool.map(lambda a: jax.block_until_ready(g(*a)), halves)), reps, warmup=0)
    row["bitwise_two_devices_vs_one"] = bool(np.array_equal(outs["one_device"], outs["two_devices"]))
    res["online"] = row
    for part in ("phase1", "online"):
        r = res[part]
        base = r["one_device_s"]["median"]
        r["ratio_two_devices"] = r["two_devices_s"]["median"] / base
        r["ratio_two_threads"] = r["two_threads_s"]["median"] / base
    return res


if __name__ == "__main__":
    print(json.dumps(bench("--quick" in sys.argv)))
