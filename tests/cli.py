"""What the CLI tests share: the tiny run's flags and helpers (the `cache` fixture is in conftest)."""
import json
import os

import pytest

from experiments.run import main

TINY = ["--seeds", "2", "--frames", "80", "--parallel-envs", "2", "--bc-steps", "5", "--bc-batch", "8",
        "--seed-frames", "40", "--ddpg-hidden", "32", "--ddpg-batch", "16", "--chunk", "1",
        "--skip-reward-check"]


def history(out):
    with open(os.path.join(out, "history.json")) as f:
        return json.load(f)


def fails(argv, capsys, match):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code != 0
    err = capsys.readouterr().err
    assert match in err, err
    return err
