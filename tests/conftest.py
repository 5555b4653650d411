import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".jax_cache")))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
# The runs a test starts cache their demos and BC encoders apart from the user's ./cache
# (the xdist workers inherit this and share it): made at the optimisation level below they
# differ from a run's in the last bits, and `experiments.tables` would read finished cells
# as stale.
os.environ.setdefault("FISH_JAX_CACHE", os.path.abspath(os.path.join(os.path.dirname(__file__), "..",
                                                                     ".pytest_cache", "fish_jax")))
# One host device: the runs a test starts in this process use one device whatever the
# machine's cores (tests/test_sharding.py runs more in subprocesses).
if "--xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=1").strip()

# The suite's time is mostly XLA compiling tiny programs: LLVM's optimisation level 0
# compiles them faster than the default and runs them fast enough (docs/test-suite.md).
# Subprocesses inherit it; a caller's own level in XLA_FLAGS wins.
if "--xla_backend_optimization_level" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += " --xla_backend_optimization_level=0"

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])


@pytest.fixture(scope="session")
def peg_env():
    import envs
    return envs.make("peg_in_cup")


@pytest.fixture(scope="session")
def peg_demos(peg_env):
    from envs.demos import collect_demos
    return collect_demos(peg_env)
