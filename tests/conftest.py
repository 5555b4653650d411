import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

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


@pytest.fixture(scope="module")
def cache(tmp_path_factory, peg_env, peg_demos):
    """The CLI tests' cache dir, holding the session's demos (the same scripted rollouts);
    one per test module, so a module's runs share its BC parameters."""
    from envs.demos import save_demos
    from experiments.common import demos_cache_path
    path = str(tmp_path_factory.mktemp("cache"))
    save_demos(demos_cache_path(peg_env, path), peg_demos)
    return path
