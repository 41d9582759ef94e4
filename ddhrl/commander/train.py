"""The Commander's training (paper §III-C, §IV-A): SAC on the imaginary canvas with the SN-GAN
reward.

``run(config, options)`` trains one Commander (``PRESETS`` or any ``CommanderTrainConfig``);
``python -m ddhrl.cli.train_commander`` is its command line. Evaluation reports the paper's Fig. 4a
quantity, the mean L2 between target and canvas (``eval/l2``), and ``eval/rel_l2`` = L2 /
L2(blank canvas), with the pixel-forgiving ``eval/rel_l2_blur`` and ``eval/chamfer_px``
(``ddhrl.core.quality``), and draws ``sketches_<step>.png`` (rows: target | sketch).

The discriminator trains inside SAC's jitted gradient step (``ddhrl.sac.Auxiliary``): every
gradient step relabels its sampled transitions with ``d(V_t, I) - d(V_{t-1}, I)`` from the
reward network (a Polyak copy by default) and takes one discriminator step on real pairs
``(I, I)`` and the sampled fake pairs ``(V_t, I)``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ddhrl.commander import discriminator as D
from ddhrl.commander import hindsight
from ddhrl.commander.config import CommanderTrainConfig
from ddhrl.commander.env import CommanderEnv, make_sketcher
from ddhrl.core import viz
from ddhrl.data import load
from ddhrl.sac import Auxiliary, driver, nstep


def load_targets(spec: str, size: int, limit: int | None) -> np.ndarray:
    return load(spec, size=size, limit=limit).images


def make_auxiliary(config: CommanderTrainConfig, axis_name: str) -> Auxiliary | None:
    """The discriminator as a learner beside SAC, or for the L2 reward hindsight targets or
    n-step returns where asked (else ``None``)."""
    if config.reward == "l2":
        if config.n_step > 1:
            return nstep.auxiliary(config.n_step, config.sac.gamma)
        return (hindsight.auxiliary(config.hindsight, config.env)
                if config.hindsight else None)
    dcfg = config.discriminator

    def init(key):
        return D.init(dcfg, key, config.env.shape)

    def relabel(state, batch, key):
        del key
        return batch.replace(reward=D.reward_from_obs(dcfg, state, batch.obs, batch.next_obs))

    def update(state, batch, key):
        del key  # the discriminator step is deterministic given the batch
        return D.update_from_obs(dcfg, state, batch.next_obs, axis_name=axis_name)

    return Auxiliary(init=init, relabel=relabel, update=update)


class BestOnValidation:
    """The actor parameters whose policy alone has scored the lowest mean rel-L2 on held-out
    ``targets`` so far, from ``params`` on; ``measures`` are their ``ddhrl.core.quality`` means
    under ``valid/``."""

    def __init__(self, env: CommanderEnv, actor, targets, params):
        self._sketch, self._targets = make_sketcher(env, actor), jnp.asarray(targets)
        self.params, self.measures = params, self._measure(params)

    def _measure(self, params) -> dict[str, float]:
        scores = self._sketch(params, self._targets)[1]
        return {f"valid/{k}": float(np.mean(v)) for k, v in scores.items()}

    def offer(self, params, loss_name: str, loss, step: int) -> dict[str, float]:
        """Validate ``params``, reached with training ``loss`` (named ``loss_name``; a
        non-finite one raises), and keep them if they are the best: the row to log."""
        loss = float(loss)
        if not np.isfinite(loss):
            raise FloatingPointError(f"{loss_name} is {loss} at step {step}")
        measures = self._measure(params)
        if measures["valid/rel_l2"] < self.measures["valid/rel_l2"]:
            self.params, self.measures = params, measures
        return {loss_name: loss, **measures, "valid/best_rel_l2": self.measures["valid/rel_l2"]}


def make_on_eval(config: CommanderTrainConfig, eval_env: CommanderEnv, run_dir):
    """Eval hook: mean L2 and ``ddhrl.core.quality`` measures on all held-out targets, and a sketch
    grid PNG."""
    targets = eval_env.targets
    blank_l2 = jnp.linalg.norm(targets.reshape(targets.shape[0], -1), axis=-1)
    n = min(config.sketches, targets.shape[0])

    def for_sac(sac):
        sketch = make_sketcher(eval_env, sac.networks.actor)

        def on_eval(step: int, state) -> dict[str, float]:
            canvases, scores = sketch(state.learner.actor_params, targets)
            rel = scores["rel_l2"]
            viz.save_grid(
                np.stack([np.asarray(targets[:n]), np.asarray(canvases[:n])]),
                run_dir / f"sketches_{step:09d}.png", row_labels=["target", "sketch"],
            )
            return {**{f"eval/{k}": float(jnp.mean(v)) for k, v in scores.items()},
                    "eval/l2": float(jnp.mean(rel * blank_l2))}

        return on_eval

    return for_sac


def run(config: CommanderTrainConfig, options: driver.RunOptions):
    """Train one Commander; returns the ``TrainResult``."""
    env = CommanderEnv(load_targets(config.data, config.env.size, config.data_limit), config.env,
                       record_episodes=config.hindsight > 0 or config.n_step > 1)
    # Evaluation uses the L2 reward: its episode return is 1 - rel-L2 of the final canvas.
    eval_env = CommanderEnv(
        load_targets(config.eval_data, config.env.size, config.eval_limit), config.env
    )
    return driver.train_sac(
        "commander", config, env, options, eval_env=eval_env,
        show=("eval/rel_l2", "training/rel_l2", "training/discriminator/loss"),
        auxiliary_fn=lambda axis: make_auxiliary(config, axis),
        on_eval=make_on_eval(config, eval_env, options.out / "commander"),
    )
