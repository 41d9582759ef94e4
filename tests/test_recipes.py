"""The recipes command: a listing with one description per recipe, the shipped pairs planned as
they were made (each stage's config the shipped one's), unknown names and foreign folders
refused in one line, and a tiny reproduction that resumes and leaves a pair ``--ckpt`` loads."""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.cli import recipes as command
from ddhrl.commander.config import CommanderTrainConfig
from ddhrl.core.checkpoint import to_jsonable
from ddhrl.deploy import policy
from ddhrl.recipes import pairs, registry
from ddhrl.sac import driver
from ddhrl.stroker.config import StrokerTrainConfig
from ddhrl.stroker.env import combine_reward, reward_terms

# What a run's config may differ in from a shipped actor's without changing its training: the
# checkpoints kept, where the data and the scene file lie on the machine that trained it, who
# simulated its evaluations' strokes (the same strokes, native or MJX: tests/test_native.py).
MACHINE_FIELDS = ("keep", "data", "eval_data", "env.xml_path", "eval_sim")


def shipped_config(pair: str, role: str):
    cls = CommanderTrainConfig if role == "commander" else StrokerTrainConfig
    return policy.read_config(policy.resolve_checkpoint(pair) / role, cls, role)


def comparable(config) -> dict:
    flat = {}

    def walk(tree, prefix):
        for key, value in tree.items():
            if isinstance(value, dict):
                walk(value, f"{prefix}{key}.")
            elif f"{prefix}{key}" not in MACHINE_FIELDS:
                flat[f"{prefix}{key}"] = value

    walk(to_jsonable(config), "")
    return flat


def stages(pair, **options):
    return {stage.name: stage for stage in pairs.plan(pair, **options)}


def test_list_has_a_header_and_one_description_per_recipe(capsys):
    assert command.main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["recipe", "trainer", "preset", "why"]
    whys = [recipe.why for recipe in registry.RECIPES.values()]
    assert len(set(whys)) == len(whys)
    for name, recipe in registry.RECIPES.items():
        assert any(line.split()[:3] == [name, recipe.trainer, recipe.preset] for line in lines)
    for name in pairs.PAIRS:
        assert any(line.startswith(f"{name} ") and "stages" in line for line in lines)
    assert command.main(["trainer", "residual"]) == 0
    assert capsys.readouterr().out == "stroker\n"
    assert command.main(["trainer", "painter"]) == 2
    assert "recipes: unknown recipe 'painter'" in capsys.readouterr().err


def test_the_shipped_pair_is_planned_as_it_was_made():
    plan = stages("pretrained")
    assert list(plan) == ["commander-s0", "head-s0", "head-s1", "head-s2", "commander",
                          "stroker-s0", "stroker-s1", "stroker-s2", "stroker"]
    trained = plan["commander-s0"]
    assert trained.recipe == "ego" and trained.config == registry.recipe_config("ego")
    shipped = shipped_config("pretrained", "commander")
    assert comparable(trained.config) == comparable(dataclasses.replace(
        shipped, env=dataclasses.replace(shipped.env, end_point_head=False)))
    # The head was fitted from the ego Commander with the settings its about.json records.
    about = json.loads((policy.PRETRAINED / "commander" / "about.json").read_text())
    fitted = {k: v for k, v in about["config"].items() if k not in ("teacher", "fit")}
    chosen = plan[f"head-s{about['config']['seed']}"]
    assert to_jsonable(dataclasses.replace(chosen.recipe.config, seed=chosen.seed)) == fitted
    assert chosen.start == "commander-s0" and chosen.recipe.valid_limit == about["valid_targets"]
    assert chosen.recipe.valid_data.endswith(":valid")
    assert plan["commander"].candidates == ("head-s0", "head-s1", "head-s2")
    for seed in (0, 1, 2):
        stroker = plan[f"stroker-s{seed}"].config
        assert stroker.seed == seed and plan[f"stroker-s{seed}"].recipe == "residual"
        assert comparable(stroker) == comparable(dataclasses.replace(
            shipped_config("pretrained", "stroker"), seed=seed))
    assert plan["stroker"].candidates == ("stroker-s0", "stroker-s1", "stroker-s2")


def test_the_earlier_and_the_paper_pairs_are_planned_as_they_were_made():
    ego = stages("ego")
    assert list(ego) == ["commander-s0", "commander", "stroker-s0", "stroker-s1", "stroker-s2",
                         "stroker"]
    assert comparable(ego["commander-s0"].config) == comparable(shipped_config("ego",
                                                                               "commander"))
    assert ego["commander"].candidates == ("commander-s0",)
    assert comparable(ego["stroker-s0"].config) == comparable(shipped_config("ego", "stroker"))
    paper = stages("paper")
    assert list(paper) == ["commander-s0", "commander", "stroker-s0", "stroker"]
    for stage, role in ((paper["commander-s0"], "commander"), (paper["stroker-s0"], "stroker")):
        assert comparable(stage.config) == comparable(shipped_config("paper", role)), role


def test_plan_options_scale_steps_pick_the_shipped_seeds_and_refuse_unknown_pairs(capsys):
    full, half = stages("pretrained"), stages("pretrained", steps_scale=0.5)
    assert half["commander-s0"].config.sac.num_timesteps == (
        full["commander-s0"].config.sac.num_timesteps // 2)
    assert half["head-s1"].recipe.config.steps_per_round == (
        full["head-s1"].recipe.config.steps_per_round // 2)
    assert list(stages("pretrained", shipped_seeds=True)) == [
        "commander-s0", "head-s1", "commander", "stroker-s0", "stroker"]
    tiny = stages("pretrained", tiny=True)
    assert tiny["stroker-s2"].config.seed == 2
    assert tiny["stroker-s2"].config.sac.num_timesteps < full["stroker-s2"].config.sac.num_timesteps
    with pytest.raises(ValueError, match="unknown pair 'painter'"):
        pairs.plan("painter")
    assert command.main(["reproduce", "painter", "--out", "nowhere"]) == 2
    assert "recipes: unknown pair 'painter'; choose from pretrained" in capsys.readouterr().err
    assert command.main(["reproduce", "ego", "--steps-scale", "0", "--out", "nowhere"]) == 2
    assert "--steps-scale must be > 0" in capsys.readouterr().err


def test_reproduce_refuses_a_folder_it_did_not_start(tmp_path, capsys):
    (tmp_path / "mine.txt").write_text("keep me")
    assert command.main(["reproduce", "ego", "--tiny", "--out", str(tmp_path)]) == 2
    assert "is not a reproduction" in capsys.readouterr().err
    assert (tmp_path / "mine.txt").read_text() == "keep me"
    out = tmp_path / "run"
    pairs.check_out(out, {"pair": "paper", "steps_scale": 1.0, "tiny": True,
                          "shipped_seeds": False})
    assert command.main(["reproduce", "ego", "--tiny", "--out", str(out)]) == 2
    assert "choose another --out" in capsys.readouterr().err


@pytest.mark.slow
def test_a_tiny_reproduction_resumes_and_leaves_a_pair_that_loads(tmp_path, capsys):
    out = tmp_path / "pair"
    plan = stages("pretrained", tiny=True)
    # An interrupted training: the first Stroker's run stopped halfway, checkpointed.
    pairs.check_out(out, {"pair": "pretrained", "steps_scale": 1.0, "tiny": True,
                          "shipped_seeds": False})
    first = plan["stroker-s0"].config
    halfway = dataclasses.replace(first, sac=dataclasses.replace(
        first.sac, num_timesteps=first.sac.num_timesteps // 2))
    registry.TRAINERS["stroker"].run(halfway, driver.RunOptions(out=out / "runs" / "stroker-s0",
                                                                progress=False))
    capsys.readouterr()
    assert command.main(["reproduce", "pretrained", "--tiny", "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"reproduce pretrained: 9 stages into {out}"
    for i, name in enumerate(plan, 1):
        assert any(line.startswith(f"[{i}/9] {name}: ") for line in lines), name
    assert any(line.startswith("[6/9] stroker-s0: resumed from env step") for line in lines)
    assert any(line.startswith("[5/9] commander: kept head-s") for line in lines)
    pair = policy.load_pair(out)
    assert pair.commander.config.env.end_point_head
    assert not plan["commander-s0"].config.env.end_point_head
    about = json.loads((out / "commander" / "about.json").read_text())
    assert about["chosen"] in ("head-s0", "head-s1", "head-s2")
    assert set(about["validation"]) == {"head-s0", "head-s1", "head-s2"}
    stroker_about = json.loads((out / "stroker" / "about.json").read_text())
    assert set(stroker_about["validation"]) == {"stroker-s0", "stroker-s1", "stroker-s2"}
    assert pair.stroker.config.seed == int(stroker_about["chosen"][-1])
    # Again: every stage is finished, nothing is trained or written.
    assert command.main(["reproduce", "pretrained", "--tiny", "--out", str(out)]) == 0
    again = capsys.readouterr().out.splitlines()
    assert sum(line.endswith(": finished earlier, skipped") for line in again) == 9


@pytest.mark.parametrize("name", [name for name in registry.RECIPES
                                  if name.startswith("scratch")])
def test_the_from_scratch_recipes_use_no_hand_made_maps_supervised_head_ik_or_fk_features(name):
    config = registry.recipe_config(name)
    if registry.RECIPES[name].trainer == "commander":
        assert config.env.ego_surround != "ink_difference"  # learned maps of the raw planes
    else:
        assert config.env.action == "joint_delta"  # no IK step under the policy
        assert not config.env.kinematic_features  # the paper's observation: joints and goal
    # The supervised end-point head is a pair's stage after training: no pair fits one here.
    assert all(name not in (recipe.commander, recipe.stroker) or recipe.head is None
               for recipe in pairs.PAIRS.values())


def test_the_shipped_scratch_pair_is_trained_by_rl_alone():
    commander = shipped_config("scratch", "commander")
    stroker = shipped_config("scratch", "stroker")
    assert commander.env.ego_surround == "learned_signed" and commander.env.end_point_head
    assert stroker.env.action == "joint_delta" and not stroker.env.kinematic_features
    assert stroker.env.goal_linear_head and stroker.env.goal_action_critic
    # The configs are the recipes' (the Commander's steps are where its run stopped).
    assert comparable(commander) == comparable(dataclasses.replace(
        registry.recipe_config("scratch10m"), seed=commander.seed))
    assert comparable(stroker) == comparable(dataclasses.replace(
        registry.recipe_config("scratchquiet"), seed=stroker.seed))
    # The Panda's Stroker is the UR5e's previous recipe's with only the arm changed.
    panda = policy.read_config(policy.resolve_checkpoint("scratch") / "stroker_panda",
                               StrokerTrainConfig, "stroker")
    assert panda.env.robot == "panda"
    assert comparable(panda) == comparable(registry.recipe_config(
        "scratchorient", seed=panda.seed, robot="panda"))


def test_commander_recipes_pick_their_best_actor_on_validation_targets_never_on_test():
    """``best/`` is chosen by the training-time evaluation, so that evaluation must not read
    the split the results report (builtin targets have no validation split: a smoke set)."""
    for name, recipe in registry.RECIPES.items():
        if recipe.trainer != "commander":
            continue
        eval_data = registry.recipe_config(name).eval_data
        assert eval_data.startswith("builtin:") or eval_data.endswith(":valid"), (name, eval_data)


def test_scratchorient_weighs_the_euler_target_like_the_tip_target():
    """Its orientation weight makes 3 deg of pen Euler error cost what 0.52 mm of tip error
    does (Eq. 2's weight 1: what 0.052 mm does), the scale at which both targets are set."""
    start, goal = jnp.zeros(3), jnp.array([0.02, 0.0, 0.0])
    # In centimetres at -10, a millimetre costs 1; 3 deg is 0.0524 rad.
    for name, millimetres in (("scratchorient", 10 * np.radians(3.0)),
                              ("scratchlinher", np.radians(3.0))):
        env = registry.recipe_config(name).env
        preferred = jnp.asarray(env.arm.preferred_pen_angles, jnp.float32)
        tilted = reward_terms(goal, start, goal, preferred + jnp.radians(jnp.array([3.0, 0.0])),
                              env)
        missed = reward_terms(goal, start, goal + jnp.array([millimetres / 1000, 0.0, 0.0]),
                              preferred, env)
        np.testing.assert_allclose(combine_reward(tilted, env.reward_scales),
                                   combine_reward(missed, env.reward_scales), atol=1e-4)


def test_under_exploration_noise_eq2_pays_short_strokes_to_overshoot_and_scratchnodir_does_not():
    """Eq. 2's cosine of the xy displacement is the same for any length along the goal's
    direction and falls with the sideways scatter over the length reached, so a noisy policy
    earns more by reaching past a short goal; without it the best is the goal itself."""
    from experiments.paper.stroker_overshoot import optimal_overshoot

    with_direction = registry.recipe_config("scratchorient").env
    without = registry.recipe_config("scratchnodir").env
    assert with_direction.reward_scales.direction == 5.0 and without.reward_scales.direction == 0
    assert dataclasses.replace(without, reward_scales=with_direction.reward_scales) == \
        with_direction  # nothing else differs
    # A 2 mm stroke under about the exploration scatter of the trained policies (results:
    # stroker_overshoot.md).
    assert optimal_overshoot(with_direction, 2.0, 6.0) > 2.0
    assert abs(optimal_overshoot(without, 2.0, 6.0)) <= 0.15
    # A long stroke barely pays either way; less noise, less overshoot (scratchquiet's way).
    assert abs(optimal_overshoot(with_direction, 30.0, 6.0)) <= 0.2
    assert optimal_overshoot(with_direction, 6.0, 2.0) < 0.25 * optimal_overshoot(
        with_direction, 6.0, 6.0)
