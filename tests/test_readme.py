"""The README's API example runs (shrunk to a tiny config and two seeds)."""
import os
import re

import numpy as np

README = os.path.join(os.path.dirname(__file__), "..", "README.md")
TINY = '["frames=60", "parallel_envs=3", "seed_frames=20", "bc_steps=3", "bc_batch=4", "ddpg.hidden=16", ' \
       '"ddpg.batch_size=8", "ddpg.critic_warmup=2"]'


def test_readme_api_example_runs():
    text = open(README).read()
    section = text[text.index("## From your own JAX code"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert '["frames=2000"]' in code and "PRNGKey(0), 5)" in code, "the example changed: update this test"
    code = code.replace('["frames=2000"]', TINY).replace("PRNGKey(0), 5)", "PRNGKey(0), 2)")
    scope = {}
    exec(compile(code, "README.md", "exec"), scope)
    metrics = scope["metrics"]
    rounds = scope["config"].for_env(scope["env_fns"](scope["env"])).rounds
    assert np.asarray(metrics["rounds"]["eval_success"]).shape == (2, rounds)
    assert np.isfinite(np.asarray(metrics["rounds"]["episode_return"])).all()
