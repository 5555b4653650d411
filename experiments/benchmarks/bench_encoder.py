"""Encoder benchmark: fish_jax.encoder (fast / plain conv) vs PyTorch CPU, same process.

`python -m experiments.benchmarks.bench_encoder [--quick]` prints the result dict as JSON.
Times are ms per call: median, min, max over `reps` runs after 2 warm-up calls;
fwd+bwd = gradient of sum(outputs) w.r.t. params (as in BC training).
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np


def _stats(ts) -> dict:
    ts = np.asarray(ts) * 1e3
    return {"median": float(np.median(ts)), "min": float(ts.min()), "max": float(ts.max()),
            "iqr": float(np.percentile(ts, 75) - np.percentile(ts, 25))}


def _time(fn, reps: int) -> dict:
    fn(); fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter(); fn(); ts.append(time.perf_counter() - t)
    return _stats(ts)


def _bench_jax(impl: str, obs, reps: int) -> dict:
    import jax
    from fish_jax.encoder import Encoder
    enc = Encoder(impl=impl)
    params = jax.jit(enc.init)(jax.random.PRNGKey(0), obs[:1])
    fwd = jax.jit(enc.apply)
    grad = jax.jit(jax.grad(lambda p, o: enc.apply(p, o).sum()))
    return {"fwd": _time(lambda: jax.block_until_ready(fwd(params, obs)), reps),
            "fwd_bwd": _time(lambda: jax.block_until_ready(grad(params, obs)), reps)}


def _bench_torch(obs_np, reps: int) -> dict:
    import torch
    torch.set_num_threads(2)
    c = obs_np.shape[-1]
    nf = 32
    out_hw = (obs_np.shape[1] - 3) // 2 + 1 - 6
    net = torch.nn.Sequential(
        torch.nn.Conv2d(c, nf, 3, stride=2), torch.nn.ReLU(),
        torch.nn.Conv2d(nf, nf, 3), torch.nn.ReLU(),
        torch.nn.Conv2d(nf, nf, 3), torch.nn.ReLU(),
        torch.nn.Conv2d(nf, nf, 3), torch.nn.ReLU(),
        torch.nn.Flatten(), torch.nn.Linear(nf * out_hw * out_hw, 512),
        torch.nn.LayerNorm(512, eps=1e-6), torch.nn.Tanh())
    # channels_last is PyTorch's fastest CPU layout here (oneDNN), and matches our NHWC input.
    net = net.to(memory_format=torch.channels_last)
    x = torch.from_numpy(np.ascontiguousarray(obs_np)).permute(0, 3, 1, 2)  # NCHW view of NHWC data

    def fwd():
        with torch.inference_mode():
            net(x.float() / 255.0 - 0.5)

    def fwd_bwd():
        net.zero_grad(set_to_none=True)
        net(x.float() / 255.0 - 0.5).sum().backward()

    return {"fwd": _time(fwd, reps), "fwd_bwd": _time(fwd_bwd, reps), "threads": torch.get_num_threads(),
            "version": torch.__version__}


def bench_encoder(batch: int = 64, reps: int = 10, quick: bool = False) -> dict:
    """Median/min/max/IQR ms for jax fast, jax plain conv and torch (fwd, fwd+bwd) + torch/jax ratios."""
    import jax.numpy as jnp
    if quick:
        batch, reps = min(batch, 8), min(reps, 3)
    rng = np.random.default_rng(0)
    obs_np = rng.integers(0, 256, (batch, 84, 84, 3), dtype=np.uint8)
    obs = jnp.asarray(obs_np)
    res = {"batch": batch, "reps": reps, "input": "uint8 [B, 84, 84, 3]",
           "jax_fast": _bench_jax("fast", obs, reps), "jax_conv": _bench_jax("conv", obs, reps)}
    try:
        import torch  # noqa: F401
    except Exception as e:  # pragma: no cover - depends on the environment
        res["torch_skipped"] = f"torch not importable: {e!r}"
        return res
    res["torch"] = _bench_torch(obs_np, reps)
    for k in ("fwd", "fwd_bwd"):
        t = res["torch"][k]["median"]
        res[f"torch_over_jax_fast_{k}"] = t / res["jax_fast"][k]["median"]
        res[f"torch_over_jax_conv_{k}"] = t / res["jax_conv"][k]["median"]
    res["jax_conv_over_fast_fwd"] = res["jax_conv"]["fwd"]["median"] / res["jax_fast"]["fwd"]["median"]
    res["jax_conv_over_fast_fwd_bwd"] = res["jax_conv"]["fwd_bwd"]["median"] / res["jax_fast"]["fwd_bwd"]["median"]
    return res


if __name__ == "__main__":
    print(json.dumps(bench_encoder(quick="--quick" in sys.argv[1:]), indent=1))
