"""Encoder benchmark: fish_jax.encoder (fast / plain conv) vs PyTorch CPU, same process,
with a roofline: the machine's measured float32 matmul peak, the encoder's FLOPs per image
counted from its layer shapes, and the GFLOP/s each implementation achieves.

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


def encoder_flops(height: int = 84, width: int = 84, channels: int = 3, num_filters: int = 32,
                  feature_dim: int = 512, head: str = "dense") -> dict:
    """Multiply-adds x 2 per image of fish_jax.encoder.Encoder, from its layer shapes: four
    3x3 VALID convolutions (the first of stride 2), then the dense head (or none for
    keypoints, whose spatial softmax is negligible).  Backward: each layer's weight
    gradient costs its forward FLOPs again, and its input gradient once more, except the
    first layer's (the pixels need none)."""
    h, w = (height - 3) // 2 + 1, (width - 3) // 2 + 1
    layers = [2 * h * w * num_filters * 9 * channels]
    for _ in range(3):
        h, w = h - 2, w - 2
        layers.append(2 * h * w * num_filters * 9 * num_filters)
    if head == "dense":
        layers.append(2 * h * w * num_filters * feature_dim)
    fwd = sum(layers)
    return {"fwd": fwd, "fwd_bwd": fwd + fwd + (fwd - layers[0]), "layers": layers}


def matmul_peak_gflops(n: int = 2048, reps: int = 10) -> dict:
    """GFLOP/s of an n x n float32 matmul on every core, by JAX (XLA:CPU) and, where
    importable, PyTorch: the best of the two is the machine's measured peak."""
    import jax
    import jax.numpy as jnp
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    mm = jax.jit(lambda x, y: x @ y)
    gflop = 2 * n ** 3 / 1e9
    out = {"n": n, "jax": gflop / (_time(lambda: jax.block_until_ready(mm(a, a)), reps)["median"] / 1e3)}
    try:
        import torch
        torch.set_num_threads(2)
        t = torch.from_numpy(np.array(a))  # a writable copy
        out["torch"] = gflop / (_time(lambda: t @ t, reps)["median"] / 1e3)
    except Exception:  # pragma: no cover - depends on the environment
        pass
    out["peak"] = max(v for k, v in out.items() if k in ("jax", "torch"))
    return out


def roofline(res: dict, peak: dict) -> dict:
    """Achieved GFLOP/s and fraction of the measured peak for each timed implementation."""
    flops = encoder_flops()
    out = {"peak_gflops": peak, "flops_per_image": flops}
    for impl in ("jax_fast", "jax_conv", "torch"):
        if isinstance(res.get(impl), dict) and "fwd" in res[impl]:
            out[impl] = {}
            for k in ("fwd", "fwd_bwd"):
                g = res["batch"] * flops[k] / (res[impl][k]["median"] / 1e3) / 1e9
                out[impl][k] = {"gflops": g, "of_peak": g / peak["peak"]}
    return out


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


def bench_encoder(batch: int = 64, reps: int = 10, quick: bool = False, peak: dict | None = None) -> dict:
    """Median/min/max/IQR ms for jax fast, jax plain conv and torch (fwd, fwd+bwd), torch/jax
    ratios and the roofline (`peak`: matmul_peak_gflops(), measured here if None)."""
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
    else:
        res["torch"] = _bench_torch(obs_np, reps)
        for k in ("fwd", "fwd_bwd"):
            t = res["torch"][k]["median"]
            res[f"torch_over_jax_fast_{k}"] = t / res["jax_fast"][k]["median"]
            res[f"torch_over_jax_conv_{k}"] = t / res["jax_conv"][k]["median"]
    res["jax_conv_over_fast_fwd"] = res["jax_conv"]["fwd"]["median"] / res["jax_fast"]["fwd"]["median"]
    res["jax_conv_over_fast_fwd_bwd"] = res["jax_conv"]["fwd_bwd"]["median"] / res["jax_fast"]["fwd_bwd"]["median"]
    res["roofline"] = roofline(res, peak or matmul_peak_gflops(reps=reps))
    return res


if __name__ == "__main__":
    print(json.dumps(bench_encoder(quick="--quick" in sys.argv[1:]), indent=1))
