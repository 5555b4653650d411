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


def _cli_output(argv, capsys, monkeypatch):
    import pytest
    from experiments.run import main
    monkeypatch.setenv("COLUMNS", "88")  # the width the README's copy was printed at
    with pytest.raises(SystemExit):
        main(argv)
    return capsys.readouterr().out.rstrip("\n")


def test_readme_quotes_the_clis_list_and_help_as_they_are(capsys, monkeypatch):
    text = open(README).read()
    blocks = re.findall(r"```text\n(.*?)\n```", text, re.S)
    assert _cli_output(["--list"], capsys, monkeypatch) in blocks, "README's --list block is stale"
    assert _cli_output(["--help"], capsys, monkeypatch) in blocks, "README's --help block is stale"
