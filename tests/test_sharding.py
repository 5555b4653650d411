"""Seeds across devices and processes (fish_jax.sharding, experiments.devices).

This test process has one host device (conftest); runs on more devices, or over two
processes with jax.distributed, go in subprocesses.
"""
import json
import os
import shutil
import socket
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fish_jax import sharding

ROOT = os.path.join(os.path.dirname(__file__), "..")
# The tiny run of tests/test_run.py with three seeds (uneven over two devices).
TINY = ["--seeds", "3", "--frames", "120", "--parallel-envs", "2", "--bc-steps", "5", "--bc-batch", "8",
        "--seed-frames", "40", "--ddpg-hidden", "32", "--ddpg-batch", "16", "--chunk", "1", "--no-media",
        "--skip-reward-check", "--eval-every", "0"]  # the reward check's compile would double the test's time, and
# the rounds' program compiles without an evaluation inside (the final one stays)


def _env(devices=None):
    env = dict(os.environ)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "host_platform_device_count" not in f]
    env["XLA_FLAGS"] = " ".join(flags)  # each subprocess picks its count (--devices)
    env.pop("JAX_COORDINATOR_ADDRESS", None)
    return env


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_pad_seeds_repeats_the_last_seed_and_over_seeds_checks_the_count():
    tree = {"a": jnp.arange(3.0), "b": jnp.arange(6.0).reshape(3, 2)}
    padded = sharding.pad_seeds(tree, 4)
    np.testing.assert_array_equal(padded["a"], [0, 1, 2, 2])
    np.testing.assert_array_equal(padded["b"][3], [4, 5])
    assert sharding.pad_seeds(tree, 3)["a"].shape == (3,)
    with pytest.raises(ValueError, match="down to 2"):
        sharding.pad_seeds(tree, 2)
    mesh = sharding.seed_mesh()
    assert mesh.size == 1 and sharding.padded_count(3, mesh) == 3
    assert sharding.padded_count(3, sharding.seed_mesh(jax.devices() * 2)) == 4  # a mesh's count only
    f = jax.jit(sharding.over_seeds(lambda x, s: jax.vmap(lambda v: v * s)(x), mesh, (0, None)))
    np.testing.assert_array_equal(sharding.to_host(f(sharding.put_seeds(tree["a"], mesh), 2.0)), [0, 2, 4])
    with pytest.raises(ValueError, match="in_axes has 1 entries for 2"):
        sharding.over_seeds(lambda x, s: x, mesh, (0,))(tree["a"], 1.0)


# A per-seed program with a scan and a cond, N seeds over the mesh (padded), each seed's
# result against the seed run alone; the scripts below set `mesh` and N first.
_EACH_SEED_AS_ALONE = r"""
import jax, jax.numpy as jnp, numpy as np
from fish_jax import sharding
def one(k):
    def body(c, x):
        c = jax.lax.cond(x > 0.5, lambda c: c * 1.01 + x, lambda c: c / 3.0, c)
        return c, c.sum()
    return jax.lax.scan(body, jnp.ones(4), jax.random.uniform(k, (50,)))
keys = jax.random.split(jax.random.PRNGKey(0), N)
alone = [jax.jit(one)(k) for k in keys]
padded = sharding.pad_seeds(keys, sharding.padded_count(N, mesh))
out = sharding.to_host(jax.jit(sharding.over_seeds(jax.vmap(one), mesh))(sharding.put_seeds(padded, mesh)))
for i, a in enumerate(alone):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(out)):
        assert np.array_equal(np.asarray(x), y[i]), i
"""

_TWO_DEVICES = r"""
import sys
sys.path.insert(0, sys.argv[1])
from experiments.devices import configure
mesh, N = configure(2), 5  # 5 seeds over 2 devices (padded to 6)
import jax
assert mesh.size == 2 and len(jax.devices()) == 2
""" + _EACH_SEED_AS_ALONE + r"""
print("ok", out[1].shape[0])
"""


def test_a_seed_batched_program_on_two_host_devices_is_bitwise_each_seed_alone():
    r = subprocess.run([sys.executable, "-c", _TWO_DEVICES, ROOT], env=_env(), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["ok", "6"]


def test_devices_beyond_the_cores_and_an_unreachable_coordinator_fail_in_one_line_writing_nothing(tmp_path):
    out = tmp_path / "run"
    too_many = os.cpu_count() + 1
    r = subprocess.run([sys.executable, "-m", "experiments.run", "--devices", str(too_many), "--out", str(out)],
                       cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and f"--devices {too_many}: this CPU has" in r.stderr, r.stderr[-2000:]
    assert len(r.stderr.strip().splitlines()[-1]) < 200 and not out.exists()
    port = _free_port()  # nothing listens there
    r = subprocess.run([sys.executable, "-m", "experiments.run", "--num-processes", "2", "--process-id", "1",
                        "--coordinator", f"127.0.0.1:{port}", "--coordinator-timeout", "3", "--out", str(out)],
                       cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr[-2000:]
    assert f"could not reach the coordinator at 127.0.0.1:{port} within 3 s" in r.stderr
    assert not out.exists()


_TWO_PROCESSES = r"""
import sys
sys.path.insert(0, sys.argv[1])
from experiments.devices import barrier, configure, is_primary
mesh = configure(1, coordinator=sys.argv[2], num_processes=2, process_id=int(sys.argv[3]))
N = 3  # over 2 processes (padded to 4), gathered whole on each
import jax
assert mesh.size == 2 and jax.process_count() == 2 and len(jax.local_devices()) == 1
""" + _EACH_SEED_AS_ALONE + r"""
barrier("checked")
if is_primary():
    print("ok", out[1].shape[0])
"""


def test_two_processes_with_gloo_run_a_seed_batched_program_as_each_seed_alone():
    """jax.distributed on 127.0.0.1, one host device per process, gloo collectives: the
    seeds are padded over the two processes, gathered whole on each, and equal each seed
    run alone; only process 0 is primary. (The CLI over two processes, below, checks a
    whole run; this one localises a failure of the mechanism in seconds.)"""
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, "-c", _TWO_PROCESSES, ROOT, f"127.0.0.1:{port}", str(i)],
                              env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (o, e) in zip(procs, outs):
        assert p.returncode == 0, e[-3000:]
    printed = [[l for l in o.splitlines() if not l.startswith("[Gloo]")] for o, _ in outs]  # gloo's own lines
    assert printed == [["ok 4"], []]


def _metrics(out):
    with open(os.path.join(out, "metrics.json")) as f:
        m = json.load(f)
    with open(os.path.join(out, "history.json")) as f:
        h = json.load(f)
    return {k: m[k] for k in ("success_per_seed", "success_per_placement")}, h


def test_two_processes_with_gloo_give_the_single_process_metrics(tmp_path, peg_env, peg_demos):
    """Three seeds over two processes of one host device each (jax.distributed on
    127.0.0.1, gloo collectives), against one process on one device: the same final
    metrics, exactly, and the same history (every round's returns, losses and
    evaluations) to 1e-5 relative (bitwise on some CPUs; on the AMD EPYC of 2026-12-24 the
    padded process's seed's losses and returns differed by 1.7e-6, a batch of three
    against one of two); only process 0 writes."""
    cache = str(tmp_path / "cache")
    single, multi = str(tmp_path / "single"), str(tmp_path / "multi")
    common = TINY + ["--devices", "1", "--cache-dir", cache]
    # conftest's demos (this worker's other files make them too), so that the three
    # processes below do not each make them
    from envs.demos import save_demos
    from experiments.common import demos_cache_path
    save_demos(demos_cache_path(peg_env, cache), peg_demos)
    shutil.copytree(cache, str(tmp_path / "cache_single"))  # each run its own phase-1 cache
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, "-m", "experiments.run", *common, "--out", single,
                               "--cache-dir", str(tmp_path / "cache_single")],
                              cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)]
    procs += [subprocess.Popen([sys.executable, "-m", "experiments.run", *common, "--out", multi,
                                "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i)],
                               cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
              for i in range(2)]
    outs = [p.communicate(timeout=1200) for p in procs]
    for p, (o, e) in zip(procs, outs):
        assert p.returncode == 0, e[-3000:]
    assert "success" in outs[1][0] and "success" not in outs[2][0]  # process 1 reports nothing
    m1, h1 = _metrics(single)
    m2, h2 = _metrics(multi)
    assert m1 == m2
    assert [sorted(r) for r in h1] == [sorted(r) for r in h2]
    for r1, r2 in zip(h1, h2):  # the rounds' skipped evaluations are NaN on both sides
        for k in r1:
            np.testing.assert_allclose(np.asarray(r1[k], float), np.asarray(r2[k], float), rtol=1e-5, err_msg=k)
    assert all(v != v for row in h1 for v in row["eval_success"]) and len(m1["success_per_seed"]) == 3
    with open(os.path.join(multi, "metrics.json")) as f:
        assert json.load(f)["devices"] == {"count": 2, "processes": 2, "platform": "cpu"}


def test_an_interrupt_inside_interrupts_deferred_waits_for_the_block(capsys):
    import signal
    import time
    from experiments.devices import interrupts_deferred
    done = []
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupts_deferred("held until the group was cached"):
                signal.raise_signal(signal.SIGINT)  # Ctrl-C while a group trains
                time.sleep(0.1)
                done.append(True)  # the block went on to its end (its cache write)
    finally:
        signal.signal(signal.SIGINT, old)
    assert done == [True] and "held until the group was cached" in capsys.readouterr().err
