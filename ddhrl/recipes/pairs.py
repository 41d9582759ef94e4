"""The shipped pairs as multi-stage recipes, and ``reproduce``, which runs every stage.

A pair recipe names the registry recipe of its Commander and of its Stroker, the seeds each
selection chose among, and whether an end-point head is fitted after the Commander's MLP
(``ddhrl.commander.head``). ``plan`` turns it into stages:

* ``Train``: one registry recipe at one seed, into ``OUT/runs/<stage>/<trainer>``;
* ``FitHead``: the head added to a trained Commander (``with_end_point_head``, seeded) and
  fitted alone, on Quick, Draw! train targets, chosen on its valid split, into
  ``OUT/heads/<stage>``;
* ``Choose``: the pair's ``OUT/commander`` or ``OUT/stroker``, the candidate best on
  validation: heads by their validation rel-L2, Strokers (each run's best-validated actor,
  ``best/``) by their mean tip error on the validation goals of every candidate's run, as the
  shipped Stroker was chosen; a single candidate is exported as it is (a Commander's last
  step, as shipped).

``OUT`` is then a pair that ``--ckpt OUT`` loads. ``reproduce`` is resumable: a finished stage
is skipped, an interrupted training resumes from its checkpoint, and ``OUT/reproduce.json``
records what ``OUT`` reproduces, so a second call with other settings is refused instead of
mixing runs. ``steps_scale`` scales every training's steps; ``tiny`` runs every stage at a
smoke size on builtin targets (the structure checked, nothing learned).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ddhrl import data
from ddhrl.commander import head
from ddhrl.core.checkpoint import (
    CONFIG_FILE,
    Checkpointer,
    CheckpointError,
    is_actor_dir,
    write_actor,
)
from ddhrl.core.outputs import write_file
from ddhrl.deploy.policy import (
    COMMANDER,
    STROKER,
    Policy,
    load_commander,
    load_stroker,
    with_end_point_head,
)
from ddhrl.recipes.registry import TRAINERS, get, recipe_config
from ddhrl.sac import driver
from ddhrl.stroker import train as stroker_train

QUICKDRAW = "data:quickdraw/quickdraw_345cat_stroke3.npz"
MANIFEST = "reproduce.json"


@dataclasses.dataclass(frozen=True)
class Seeds:
    """The seeds a selection chose among, and the one it chose when the pair was shipped."""

    candidates: tuple[int, ...]
    shipped: int


@dataclasses.dataclass(frozen=True)
class HeadRecipe:
    """An end-point head fitted after the Commander's MLP at each seed, the best on the
    validation targets kept."""

    seeds: Seeds
    config: head.HeadFitConfig = head.HeadFitConfig()
    train_data: str = f"{QUICKDRAW}:train"
    valid_data: str = f"{QUICKDRAW}:valid"
    train_pool: int = 8192
    """Training targets loaded (evenly spaced); each seed draws its rounds' targets from them."""
    valid_limit: int = 256


@dataclasses.dataclass(frozen=True)
class PairRecipe:
    """How a shipped pair was made: its recipes, the seeds chosen among, and its head."""

    commander: str
    """The Commander's registry recipe, trained at its own seed."""
    stroker: str
    """The Stroker's registry recipe, trained at each of ``stroker_seeds``."""
    stroker_seeds: Seeds
    head: HeadRecipe | None
    why: str


PAIRS: dict[str, PairRecipe] = {
    "pretrained": PairRecipe(
        "ego", "residual", Seeds((0, 1, 2), 0), HeadRecipe(Seeds((0, 1, 2), 1)),
        "the shipped pair: the ego Commander with an end-point head fitted after its MLP, "
        "the residual Stroker"),
    "ego": PairRecipe(
        "ego", "residual", Seeds((0, 1, 2), 0), None,
        "the pair shipped before the head: the ego Commander's MLP alone, the same Stroker"),
    "paper": PairRecipe(
        "paper", "paperstroker", Seeds((0,), 0), None,
        "the paper's agent as written: both trainers' paper presets"),
}

# Smoke sizes: every stage runs its code in seconds on a CPU, on builtin targets. Applied in
# order, each value checked against those before it (envs, then the replay within them).
_TINY_SAC = {"sac.num_envs": 8, "sac.min_replay_size": 32, "sac.replay_size": 256,
             "sac.batch_size": 16, "sac.updates_per_step": 1, "sac.log_every": 64,
             "sac.num_eval_envs": 4, "save_every": 64}
TINY_TRAIN = {
    "commander": {**_TINY_SAC, "data": "builtin:train", "eval_data": "builtin:test",
                  "data_limit": 16, "eval_limit": 4, "sketches": 2, "sac.num_timesteps": 128,
                  "sac.eval_every": 128},
    "stroker": {**_TINY_SAC, "eval_envs": 2, "eval_strokes": 2, "sac.num_timesteps": 128,
                "sac.eval_every": 64},
}
TINY_HEAD = {"config": head.HeadFitConfig(rounds=1, targets_per_round=2, steps_per_round=2,
                                          batch_size=8, eval_every=1, plan_batch=2,
                                          refine=dataclasses.replace(
                                              head.HeadFitConfig.refine, steps=2)),
             "train_data": "builtin:train", "valid_data": "builtin:test", "train_pool": 2,
             "valid_limit": 2}


@dataclasses.dataclass(frozen=True)
class Train:
    """A registry recipe trained at one seed; finished once its latest checkpoint is at its
    last step, resumed from that checkpoint otherwise."""

    name: str
    recipe: str
    config: Any

    @property
    def trainer(self) -> str:
        return get(self.recipe).trainer

    def describe(self) -> str:
        return (f"train recipe {self.recipe} ({self.trainer}) at seed {self.config.seed} for "
                f"{self.config.sac.num_timesteps} env steps")

    def run_dir(self, out: Path) -> Path:
        return out / "runs" / self.name / self.trainer

    def latest_step(self, out: Path) -> int | None:
        run_dir = self.run_dir(out)
        if not (run_dir / CONFIG_FILE).is_file():
            return None
        checkpointer = Checkpointer(run_dir, self.config, mutable=("sac.num_timesteps",))
        try:
            return checkpointer.latest_step()
        finally:
            checkpointer.close()

    def done(self, out: Path) -> bool:
        latest = self.latest_step(out)
        return latest is not None and latest >= self.config.sac.num_timesteps

    def run(self, out: Path, stages: dict, progress: bool, log: Callable[[str], None]) -> str:
        latest = self.latest_step(out)
        options = driver.RunOptions(out=out / "runs" / self.name, resume=latest is not None,
                                    progress=progress)
        result = TRAINERS[self.trainer].run(self.config, options)
        resumed = f"resumed from env step {latest}, " if latest is not None else ""
        return f"{resumed}trained to env step {int(result.state.env_steps)}"


@dataclasses.dataclass(frozen=True)
class FitHead:
    """An end-point head added to a trained Commander and fitted alone; finished once its
    actor is written (a fit takes minutes: an interrupted one starts again)."""

    name: str
    start: str
    """The ``Train`` stage whose Commander the head is added to."""
    recipe: HeadRecipe
    seed: int

    def describe(self) -> str:
        return (f"fit an end-point head on {self.start}'s Commander at seed {self.seed} "
                f"({self.recipe.config.rounds} rounds x {self.recipe.config.steps_per_round} "
                "Adam steps)")

    def dest(self, out: Path) -> Path:
        return out / "heads" / self.name

    def done(self, out: Path) -> bool:
        return is_actor_dir(self.dest(out))

    def run(self, out: Path, stages: dict, progress: bool, log: Callable[[str], None]) -> str:
        config = dataclasses.replace(self.recipe.config, seed=self.seed)
        start = stages[self.start]
        commander = with_end_point_head(load_commander(start.run_dir(out)),
                                        jax.random.PRNGKey(self.seed))
        size = commander.config.env.size
        needed = config.rounds * config.targets_per_round
        train = data.load(self.recipe.train_data, size,
                          limit=max(self.recipe.train_pool, needed)).images
        valid = data.load(self.recipe.valid_data, size, limit=self.recipe.valid_limit).images
        def report(step: int, metrics: dict) -> None:
            if progress and "valid/rel_l2" in metrics:
                log(f"{self.name}: Adam step {step}, valid rel-L2 {metrics['valid/rel_l2']:.4f}")

        params, best = head.fit_head(commander, train, valid, config, report)
        about = {"stage": self.name, "start": self.start, "seed": self.seed,
                 "config": dataclasses.asdict(config), "valid_targets": len(valid), **best}
        write_actor(self.dest(out), commander.config, params, about)
        return f"valid rel-L2 {best['valid/rel_l2']:.4f}"


@dataclasses.dataclass(frozen=True)
class Choose:
    """The pair's Commander or Stroker: the candidate best on validation (the module doc)."""

    role: str
    """``COMMANDER`` or ``STROKER``: the pair's folder this writes."""
    candidates: tuple[str, ...]
    """Stage names: ``FitHead`` stages, or ``Train`` stages of the role's trainer."""

    @property
    def name(self) -> str:
        return self.role

    def describe(self) -> str:
        if len(self.candidates) == 1:
            return f"export {self.candidates[0]}'s {self.role}"
        return f"keep the {self.role} best on validation of {', '.join(self.candidates)}"

    def dest(self, out: Path) -> Path:
        return out / self.role

    def done(self, out: Path) -> bool:
        return is_actor_dir(self.dest(out))

    def run(self, out: Path, stages: dict, progress: bool, log: Callable[[str], None]) -> str:
        offered = {name: _candidate(stages[name], out, self.role) for name in self.candidates}
        if len(offered) == 1:
            (best, policy), = offered.items()
            write_actor(self.dest(out), policy.config, policy.actor_params, {"chosen": best})
            return f"exported {best}"
        scores = (_stroke_validation(offered) if self.role == STROKER
                  else {name: _head_validation(stages[name], out) for name in offered})
        best = min(scores, key=lambda name: _finite(scores[name]))
        about = {"chosen": best, "validation": {k: _finite(v) for k, v in scores.items()},
                 "measure": "eval/tip_error_mm" if self.role == STROKER else "valid/rel_l2"}
        write_actor(self.dest(out), offered[best].config, offered[best].actor_params, about)
        return f"kept {best} of " + ", ".join(f"{k} {v:.4f}" for k, v in scores.items())


Stage = Train | FitHead | Choose


def _finite(value: float) -> float:
    return value if np.isfinite(value) else np.inf


def _candidate(stage, out: Path, role: str) -> Policy:
    """What a stage offers a ``Choose``: a head's actor, a Stroker run's best-validated
    actor, a Commander run's last step."""
    if isinstance(stage, FitHead):
        return load_commander(stage.dest(out))
    if role == STROKER:
        best = stage.run_dir(out) / driver.BEST
        if not is_actor_dir(best):
            raise CheckpointError(f"{stage.run_dir(out)} has no best-validated actor "
                                  f"({driver.BEST}/): its run never evaluated")
        return load_stroker(best)
    return load_commander(stage.run_dir(out))


def _head_validation(stage: FitHead, out: Path) -> float:
    """A head's validation rel-L2 as its fit measured it."""
    about = json.loads((stage.dest(out) / "about.json").read_text())
    return float(about["valid/rel_l2"])


def _stroke_validation(strokers: dict[str, Policy]) -> dict[str, float]:
    """Each Stroker's mean tip error on the validation goals of every candidate's run
    (``stroker.train.validation_key`` of each one's seed), in physics, as its runs evaluate."""
    configs = [policy.config for policy in strokers.values()]
    scores = {}
    for name, policy in strokers.items():
        config = policy.config
        evaluate = stroker_train.make_stroke_evaluator(
            stroker_train.evaluation_env(config),
            stroker_train.deterministic_policy(policy.networks.actor), config.eval_envs,
            config.eval_strokes)
        runs = [jax.device_get(evaluate(policy.actor_params, stroker_train.validation_key(c)))
                for c in configs]
        strokes = {k: np.concatenate([run[k] for run in runs]) for k in runs[0]}
        scores[name] = stroker_train.summarise_strokes(strokes)["eval/tip_error_mm"]
    return scores


def _scaled_train_config(recipe: str, trainer: str, seed: int | None, steps_scale: float,
                         tiny: bool):
    config = recipe_config(recipe, seed)
    if tiny:
        for key, value in TINY_TRAIN[trainer].items():
            config = driver.override(config, key, json.dumps(value))
    elif steps_scale != 1.0:
        steps = max(1, round(config.sac.num_timesteps * steps_scale))
        config = dataclasses.replace(config, sac=dataclasses.replace(config.sac,
                                                                     num_timesteps=steps))
    return config


def _scaled_head(recipe: HeadRecipe, steps_scale: float, tiny: bool) -> HeadRecipe:
    if tiny:
        return dataclasses.replace(recipe, **TINY_HEAD)
    steps = max(1, round(recipe.config.steps_per_round * steps_scale))
    return dataclasses.replace(recipe, config=dataclasses.replace(recipe.config,
                                                                  steps_per_round=steps))


def get_pair(name: str) -> PairRecipe:
    if name not in PAIRS:
        raise ValueError(f"unknown pair {name!r}; choose from {', '.join(PAIRS)}")
    return PAIRS[name]


def plan(name: str, *, steps_scale: float = 1.0, tiny: bool = False,
         shipped_seeds: bool = False) -> list[Stage]:
    """The stages that reproduce pair ``name``, in order (the module doc). ``shipped_seeds``:
    only the seed each selection chose when the pair was shipped, no other candidate."""
    if not steps_scale > 0:
        raise ValueError(f"--steps-scale must be > 0, got {steps_scale}")
    pair = get_pair(name)

    def seeds(selection: Seeds) -> tuple[int, ...]:
        return (selection.shipped,) if shipped_seeds else selection.candidates

    commander = get(pair.commander)
    config = _scaled_train_config(pair.commander, commander.trainer, None, steps_scale, tiny)
    trained = Train(f"{COMMANDER}-s{config.seed}", pair.commander, config)
    stages: list[Stage] = [trained]
    if pair.head is None:
        stages.append(Choose(COMMANDER, (trained.name,)))
    else:
        recipe = _scaled_head(pair.head, steps_scale, tiny)
        heads = [FitHead(f"head-s{seed}", trained.name, recipe, seed)
                 for seed in seeds(pair.head.seeds)]
        stages += [*heads, Choose(COMMANDER, tuple(h.name for h in heads))]
    strokers = [Train(f"{STROKER}-s{seed}", pair.stroker, _scaled_train_config(
        pair.stroker, get(pair.stroker).trainer, seed, steps_scale, tiny))
        for seed in seeds(pair.stroker_seeds)]
    return [*stages, *strokers, Choose(STROKER, tuple(s.name for s in strokers))]


def check_out(out: Path, settings: dict) -> None:
    """Refuses an ``out`` that holds anything but a reproduction with these ``settings``
    (``MANIFEST``), then records them there: resuming must not mix two runs' stages."""
    manifest = out / MANIFEST
    if manifest.is_file():
        try:
            saved = json.loads(manifest.read_text())
        except ValueError as error:
            raise ValueError(f"{manifest} is not a reproduction's record: {error}") from None
        if saved != settings:
            raise ValueError(f"{out} reproduces {json.dumps(saved)}, not "
                             f"{json.dumps(settings)}; choose another --out")
        return
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"{out} exists and is not a reproduction (no {MANIFEST}); choose "
                         "another --out")
    write_file(manifest, json.dumps(settings, indent=2) + "\n")


def reproduce(name: str, out: str | Path, *, steps_scale: float = 1.0, tiny: bool = False,
              shipped_seeds: bool = False, progress: bool | None = None,
              log: Callable[[str], None] = print) -> Path:
    """Run every stage of pair ``name`` into ``out`` (the module doc), one line per stage as it
    starts and ends; ``progress`` (default: on a terminal) shows the trainers' progress bars
    and each validation of a head's fit."""
    out = Path(out)
    stages = plan(name, steps_scale=steps_scale, tiny=tiny, shipped_seeds=shipped_seeds)
    check_out(out, {"pair": name, "steps_scale": steps_scale, "tiny": tiny,
                    "shipped_seeds": shipped_seeds})
    progress = sys.stderr.isatty() if progress is None else progress
    by_name = {stage.name: stage for stage in stages}
    log(f"reproduce {name}: {len(stages)} stages into {out}")
    for i, stage in enumerate(stages, 1):
        where = f"[{i}/{len(stages)}] {stage.name}"
        if stage.done(out):
            log(f"{where}: finished earlier, skipped")
            continue
        log(f"{where}: {stage.describe()}")
        log(f"{where}: {stage.run(out, by_name, progress, log)}")
    log(f"reproduce {name}: the pair is {out} (--ckpt {out})")
    return out
