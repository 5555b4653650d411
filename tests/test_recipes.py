"""Recipes are complete configs; --set overrides are typed and checked."""
import dataclasses

import pytest

from fish_jax.recipes import RECIPES, OverrideError, TaskFacts, apply_overrides, make_config, override_names


def test_every_recipe_is_a_complete_config_of_its_task_facts():
    facts = TaskFacts(base_policy="openloop", seed_frames=200, bc_steps=5000)
    for name in RECIPES:
        cfg = make_config(name, facts)
        assert cfg.seed_frames == 200 and cfg.bc_steps == 5000
    assert make_config("paper", facts).base == "openloop"  # the paper's base is the task's
    paper = make_config("paper", TaskFacts())
    assert (paper.encoder, paper.ot_features, paper.agent_features, paper.ot_cost) == ("dense", "z", "z", "cosine")
    assert (paper.ddpg.hidden, paper.ddpg.std, paper.ddpg.std_clip, paper.ddpg.noise_corr) == (1024, 0.1, 0.3, 0.0)
    assert (paper.ddpg.critic_warmup, paper.ddpg.actor_delay) == (0, 1)


def test_overrides_reach_every_field_with_its_type():
    cfg = make_config("fish", TaskFacts(), ["ddpg.std=0.1", "bc_steps=7", "ot_cost=cosine", "ot_dims=1,2",
                                            "ddpg.use_base_action=false"])
    assert (cfg.ddpg.std, cfg.bc_steps, cfg.ot_cost, cfg.ot_dims, cfg.ddpg.use_base_action) == (
        0.1, 7, "cosine", (1, 2), False)
    assert isinstance(cfg.bc_steps, int) and isinstance(cfg.ddpg.std, float)
    assert "ddpg.std" in override_names() and "bc_steps" in override_names()
    base = make_config("fish", TaskFacts())
    assert dataclasses.asdict(apply_overrides(base, [])) == dataclasses.asdict(base)


@pytest.mark.parametrize("bad, message", [
    (["nope=1"], "unknown field 'nope'; valid fields: .*ddpg.std"),
    (["ddpg.std=abc"], "expected a float"),
    (["bc_steps=1.5"], "expected an int"),
    (["ddpg.noise_corr=1.0"], r"must be in \[0, 1\)"),
    (["parallel_envs=0"], "must be > 0"),
    (["bc_steps"], "expected FIELD=VALUE"),
])
def test_bad_overrides_name_what_is_valid(bad, message):
    with pytest.raises(OverrideError, match=message):
        make_config("fish", TaskFacts(), bad)


def test_unknown_recipe_lists_the_valid_ones():
    with pytest.raises(OverrideError, match="valid recipes: fish, paper"):
        make_config("nope", TaskFacts())
