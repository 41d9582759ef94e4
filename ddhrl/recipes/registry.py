"""The named training recipes behind the results: a trainer, a preset, overrides, and why.

A recipe is what a GPU or CPU run of one trainer trained: the preset of
``ddhrl.commander.config`` or ``ddhrl.stroker.config`` (and ``ddhrl.stroker.train``'s
``residual``), then overrides dotted as ``--set`` takes them. Every recipe keeps one checkpoint
(``keep=1``): a run carried from call to call on a rented machine packs only that. The
shipped pairs' multi-stage recipes (``ddhrl.recipes.pairs``) name their trainings here.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from ddhrl.commander import config as commander_config
from ddhrl.commander import train as commander
from ddhrl.sac import driver
from ddhrl.stroker import config as stroker_config
from ddhrl.stroker import train as stroker

TRAINERS = {"commander": commander, "stroker": stroker}
"""Each trainer's module; its ``run(config, options)`` trains one run."""
PRESETS = {"commander": commander_config.PRESETS, "stroker": stroker_config.PRESETS}


@dataclasses.dataclass(frozen=True)
class Recipe:
    """One trainer's run: its preset, the overrides on it, and what the run was for."""

    trainer: str
    """"commander" or "stroker"."""
    preset: str
    overrides: dict[str, Any]
    """Dotted config field -> value (a JSON value, as ``--set`` reads it)."""
    why: str

    def config(self):
        """The preset with ``keep=1`` and the overrides applied."""
        config = PRESETS[self.trainer][self.preset]
        for key, value in {"keep": 1, **self.overrides}.items():
            config = driver.override(config, key, json.dumps(value))
        return config


_LR_1E3 = {"sac.actor_lr": 1e-3, "sac.critic_lr": 1e-3, "sac.alpha_lr": 1e-3}
_TINY_2M = {"sac.num_timesteps": 2_000_000, "sac.hidden": [256, 256],
            "sac.final_lr_fraction": 0.1, "save_every": 100_000_000, "eval_envs": 256,
            "eval_strokes": 50, "sac.eval_every": 500_000}
# MJX physics at 512 arms and 64 updates a step keeps the tiny preset's 8 strokes per update
# and its updates; at 64 arms the GPU waits on each substep's launches.
_PHYSICS_512 = {"env.mode": "physics", "sac.num_envs": 512, "sac.updates_per_step": 64}
# The GPU Stroker runs saw the kinematic features (the paper preset's observation is the paper's).
_STROKER = {"save_replay": False, "env.kinematic_features": True}

_SCRATCH_COMMANDER = {"env.ego_surround": "learned_signed", "sac.share_critic_encoder": True,
                      "env.end_point_head": True}
_SCRATCH_STROKER = {"save_replay": False, "env.mode": "kinematic", **_LR_1E3,
                    "sac.final_lr_fraction": 0.1, "env.reward_scales.tilt_excess": -20.0}
# Eq. 2's orientation weight at the targets' scale: 3 deg of Euler error (0.052 rad) then costs
# 0.52, what 0.52 mm of tip error costs in centimetres at -10.
_ORIENT_AT_TARGET_SCALE = {"env.reward_scales.orientation": -10.0}
_SCRATCH_ORIENT = {**_SCRATCH_STROKER, **_ORIENT_AT_TARGET_SCALE, "env.goal_linear_head": True,
                   "env.goal_action_critic": True, "hindsight": 0.5}
"""``scratchorient``'s overrides, that its variants change (the shipped UR5e Stroker's
``scratchquiet`` among them; the shipped Panda Stroker's is ``scratchorient`` itself)."""

RECIPES: dict[str, Recipe] = {
    "smoke": Recipe("stroker", "tiny", {}, "the tiny Stroker preset: a machine's first check"),
    "paper": Recipe("commander", "paper", {}, "the Commander as the paper trains it (Eq. 1)"),
    "ego": Recipe("commander", "ego", {},
                  "the shipped Commander's recipe: L2 reward, ego encoder"),
    "eq1": Recipe("commander", "ego", {"reward": "discriminator"},
                  "ego with the paper's discriminator reward (Eq. 1): the reward alone changed"),
    "eq1w": Recipe("commander", "ego", {"reward": "discriminator",
                                        "discriminator.loss": "wgan"},
                   "eq1 with the Wasserstein critic loss (Learning to Paint's): hinge stops "
                   "grading fakes once they are past its margin"),
    "eq1gp": Recipe("commander", "ego", {"reward": "discriminator",
                                         "discriminator.loss": "wgan-gp"},
                    "eq1 with Learning to Paint's gradient penalty: a unit slope from each "
                    "fake to its real makes d grade closeness (discriminator_probe_wgan_gp.md)"),
    "eq1gps": Recipe("commander", "ego", {"reward": "discriminator",
                                          "discriminator.loss": "wgan-gp",
                                          "sac.reward_scale": 3.7},
                     "eq1gp at ego's reward scale over the probe's step_scale "
                     "(discriminator_probe_wgan_gp.md): its stroke reward at the L2 reward's size"),
    # The controlled ablation: from ego, one factor back to the paper's each.
    "cnn": Recipe("commander", "ego", {"sac.encoder": "cnn"},
                  "ego with the paper's CNN on canvas, pen and target: the encoder alone"),
    "egoraw": Recipe("commander", "ego", {"env.ego_surround": "raw"},
                     "ego with raw canvas and target planes in its surround, no hand-made "
                     "difference maps"),
    "egolearned": Recipe("commander", "ego", {"env.ego_surround": "learned"},
                         "ego whose surround pools maps of canvas and target learned with the "
                         "networks (a 1x1 convolution and relu) in place of the hand-made ones"),
    "egosigned": Recipe("commander", "ego", {"env.ego_surround": "learned_signed"},
                        "egolearned with each learned map beside its opposite, relu(z) and "
                        "relu(-z): no map starts dead, and excess ink comes with missing ink"),
    "egoshared": Recipe("commander", "ego", {"env.ego_surround": "learned_signed",
                                             "sac.share_critic_encoder": True},
                        "egosigned whose twin critics read one learned surround, trained by "
                        "both critics' losses, in place of one each"),
    "scale1": Recipe("commander", "ego", {"sac.reward_scale": 1, "sac.init_alpha": 1},
                     "ego at the paper preset's reward scale and initial temperature (1, 1)"),
    "centre": Recipe("commander", "ego", {"env.pen_start": "centre"},
                     "ego with training episodes starting at the centre, as the paper's do"),
    "egoresumed": Recipe("commander", "ego", {},
                         "ego resumed without its replay buffer (--steps) where eq1gps's runs "
                         "were (results/commander_ablation/README.md): its L2 comparator at "
                         "equal settings"),
    "residual": Recipe("stroker", "residual", {},
                       "the shipped Stroker's recipe: a learned residual on an inverse-"
                       "kinematics step, trained in native physics"),
    "paperstroker": Recipe("stroker", "paper", {"sac.fused_passes": False},
                           "the paper Stroker as checkpoints/paper ships it, trained on a CPU "
                           "(critic and actor passes apart: faster there, the same updates)"),
    "stroker": Recipe("stroker", "paper", _STROKER,
                      "the paper Stroker with the kinematic observation features"),
    "s5m": Recipe("stroker", "paper", {**_STROKER, "env.kinematic_features": False},
                  "the paper Stroker on a GPU, joint angles only (the paper's observation)"),
    "decay": Recipe("stroker", "paper", {**_STROKER, "sac.final_lr_fraction": 0.1},
                    "learning rates decayed linearly to 10%"),
    "box12": Recipe("stroker", "paper", {**_STROKER, "sac.final_lr_fraction": 0.1,
                                         "env.max_joint_delta": 0.12},
                    "decay at a 0.12 rad action box (fewer goals out of reach)"),
    "kin": Recipe("stroker", "paper", {**_STROKER, "env.mode": "kinematic"},
                  "the paper preset trained in forward kinematics"),
    "lr3": Recipe("stroker", "paper", {**_STROKER, **_LR_1E3}, "1e-3 learning rates"),
    "kinlr3": Recipe("stroker", "paper", {**_STROKER, "env.mode": "kinematic", **_LR_1E3},
                     "the tiny recipe's two changes at the paper's size"),
    **{f"tiny{seed}d": Recipe("stroker", "tiny", {"seed": seed, **_TINY_2M},
                              f"the tiny recipe at 256 x 256, 2M strokes, decayed rates, "
                              f"seed {seed}")
       for seed in (1, 3, 4)},
    **{f"tinyp{seed}": Recipe("stroker", "tiny", {"seed": seed, **_TINY_2M, **_PHYSICS_512},
                              f"the tiny 2M-stroke recipe trained in MJX physics, seed {seed}")
       for seed in (1, 2)},
    # From scratch (RL alone, raw observations, no IK): the Commander sees only the raw planes
    # about the pen (a learned surround) and places end points with a head SAC trains.
    "scratch": Recipe("commander", "ego", _SCRATCH_COMMANDER,
                      "egoshared with the end-point head trained by SAC from the start, end to "
                      "end: no supervised stage, no hand-made maps"),
    "scratchhind": Recipe("commander", "ego", {**_SCRATCH_COMMANDER, "hindsight": 0.5},
                          "scratch with half of each batch's targets relabelled with a canvas "
                          "its own episode drew later (ddhrl.commander.hindsight)"),
    "scratchnstep": Recipe("commander", "ego", {**_SCRATCH_COMMANDER, "n_step": 5},
                           "scratch with 5-step returns (ddhrl.sac.nstep): a stroke's worth "
                           "reaches the critic in a fifth of the updates"),
    "scratch10m": Recipe("commander", "ego", {**_SCRATCH_COMMANDER,
                                              "sac.num_timesteps": 10_000_000},
                         "scratch for 10M steps: its validation error still falls at 3M"),
    "scratchb256": Recipe("commander", "ego", {**_SCRATCH_COMMANDER, "sac.batch_size": 256},
                          "scratch with batches of 256 for 64: each update of the end-point "
                          "head averages four times the strokes (budget flattens by 10M)"),
    "scratch10mb256": Recipe("commander", "ego", {**_SCRATCH_COMMANDER, "sac.batch_size": 256,
                                                 "sac.num_timesteps": 10_000_000},
                             "scratchb256 for scratch10m's 10M steps: at 3M the larger "
                             "batches matched what the smaller ones reached at 10M"),
    "scratchblur": Recipe("commander", "ego", {**_SCRATCH_COMMANDER, "sac.batch_size": 256,
                                               "env.reward_blur_weight": 1.0},
                          "scratchb256 paid also for the fall of the blurred rel-L2 (1 px, "
                          "weight 1: the refinement's loss): its strokes miss across the line "
                          "more than pretrained's (experiments/results/"
                          "commander_corrections.md), and unblurred a near miss earns little "
                          "more than a far one"),
    "scratchstroker": Recipe("stroker", "paper", _SCRATCH_STROKER,
                             "the paper's observation and action at the tiny recipe's learning "
                             "rates, decayed, trained in forward kinematics, with the tilt band"),
    "scratchher": Recipe("stroker", "paper", {**_SCRATCH_STROKER, "hindsight": 0.5},
                         "scratchstroker with half of each batch relabelled with the goal its "
                         "stroke reached (ddhrl.stroker.hindsight)"),
    "scratchlinear": Recipe("stroker", "paper", {**_SCRATCH_STROKER,
                                                 "env.goal_linear_head": True,
                                                 "env.goal_action_critic": True},
                            "scratchstroker with goal-linear networks: the actor's joint "
                            "changes and the critics' features linear in the goal's "
                            "displacement and the action, gains learned from the pose"),
    "scratchlinher": Recipe("stroker", "paper", {**_SCRATCH_STROKER,
                                                 "env.goal_linear_head": True,
                                                 "env.goal_action_critic": True,
                                                 "hindsight": 0.5},
                            "scratchlinear with half of each batch relabelled with the goal its "
                            "stroke reached (scratchher's relabelling on the goal-linear "
                            "networks)"),
    "scratchcpu": Recipe("stroker", "tiny", {
        "env.kinematic_features": False, "env.goal_linear_head": True,
        "env.goal_action_critic": True, "env.reward_scales.tilt_excess": -20.0,
        "sac.num_timesteps": 1_000_000, "sac.replay_size": 300_000, "sac.eval_every": 100_000},
        "the from-scratch Stroker on 2 CPU cores: the tiny preset from the paper's observation "
        "with the goal-linear networks and the tilt band, 1M kinematic strokes"),
    "scratchcpunarrow": Recipe("stroker", "tiny", {
        "env.kinematic_features": False, "env.goal_linear_head": True,
        "env.goal_action_critic": True, "env.reward_scales.tilt_excess": -20.0,
        "env.tilt_tolerance_deg": 2.0,
        "sac.num_timesteps": 1_000_000, "sac.replay_size": 300_000, "sac.eval_every": 100_000},
        "scratchcpu with the tilt band narrowed from 10 to 2 degrees: the pen's Euler error "
        "drifts to 7 within the band, where the target is 3"),
    "scratchorient": Recipe("stroker", "paper", _SCRATCH_ORIENT,
                            "scratchlinher with Eq. 2's orientation weighed 10 per radian for "
                            "1: the 3 deg Euler target then costs what the 0.5 mm tip target "
                            "does, where at 1 a degree weighs as 0.017 mm and the pen drifts"),
    "scratchorient20m": Recipe("stroker", "paper", {**_SCRATCH_ORIENT,
                                                    "sac.num_timesteps": 20_000_000},
                               "scratchorient for 20M strokes: its tip error still falls at 5M"),
    "scratchnodir": Recipe("stroker", "paper", {**_SCRATCH_ORIENT,
                                                "env.reward_scales.direction": 0.0},
                           "scratchorient without Eq. 2's direction term: its cosine is the "
                           "same for any length along the goal's direction, so under the "
                           "policy's exploration noise it pays a short stroke to overshoot "
                           "(experiments/results/stroker_overshoot.md); the distance term "
                           "alone has its best at the goal"),
    "scratchquiet": Recipe("stroker", "paper", {**_SCRATCH_ORIENT,
                                                "sac.target_entropy": -12.0},
                           "scratchorient with Eq. 2 whole and less exploration noise: a "
                           "target entropy of -12 (-2 a joint) for the UR5e's -6 scales its noise "
                           "by about 1/e, and the overshoot Eq. 2 pays a short stroke falls "
                           "faster than the noise"),
    "scratchquiet15m": Recipe("stroker", "paper", {**_SCRATCH_ORIENT,
                                                   "sac.target_entropy": -12.0,
                                                   "sac.num_timesteps": 15_000_000},
                              "scratchquiet for 15M strokes: its validation tip error still "
                              "falls at 5M"),
    "scratchcpuorient": Recipe("stroker", "tiny", {
        "env.kinematic_features": False, "env.goal_linear_head": True,
        "env.goal_action_critic": True, "env.reward_scales.tilt_excess": -20.0,
        **_ORIENT_AT_TARGET_SCALE,
        "sac.num_timesteps": 1_000_000, "sac.replay_size": 300_000, "sac.eval_every": 100_000},
        "scratchcpu with scratchorient's orientation weight: its CPU screen"),
    "scratchprecise": Recipe("stroker", "paper", {**_SCRATCH_STROKER,
                                                  "env.goal_linear_head": True,
                                                  "env.goal_action_critic": True,
                                                  "sac.target_entropy": -24.0},
                             "scratchlinear with a target entropy of -24 (-4 a joint, a joint "
                             "noise of ~0.4 mrad) for -6 (~9 mrad, millimetres at the tip)"),
    "tinypb1": Recipe("stroker", "tiny", {"seed": 1, **_TINY_2M, **_PHYSICS_512,
                                          "env.reward_scales.tilt_excess": -20},
                      "tinyp1 with the tilt band, against Eq. 2 as written (tinyp1)"),
}


def get(name: str) -> Recipe:
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; choose from {', '.join(RECIPES)}")
    return RECIPES[name]


def recipe_config(name: str, seed: int | None = None, steps: int | None = None,
                  robot: str | None = None):
    """Recipe ``name``'s config, at ``seed``, stopping at ``steps`` env steps in all (a later
    resume may extend a run that way) and, for a Stroker recipe, on arm ``robot``
    (``ddhrl.stroker.arms``: the same recipe on another arm), where given."""
    recipe = get(name)
    config = recipe.config()
    if robot is not None:
        if recipe.trainer != "stroker":
            raise ValueError(f"recipe {name} trains a {recipe.trainer}, which drives no arm: "
                             "--robot is for Stroker recipes")
        config = driver.override(config, "env.robot", json.dumps(robot))
    if seed is not None:
        config = dataclasses.replace(config, seed=seed)
    if steps is not None:
        config = dataclasses.replace(config, sac=dataclasses.replace(config.sac,
                                                                     num_timesteps=steps))
    return config
