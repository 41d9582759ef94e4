"""Soft Actor-Critic training: one pure, jittable implementation of the step, two drivers.

An *iteration* is one vectorised env step of ``num_envs`` envs, its insertion into the
replay buffer, then ``updates_per_step`` gradient steps in a ``lax.scan``; ``run(state, n)``
scans ``n`` iterations. Before the first gradient step, ``prefill`` scans the same collection
code without updates until ``min_replay_size`` transitions are stored (Brax's semantics: the
initial policy acts, and those steps count towards ``num_timesteps``). An optional
``Auxiliary`` learner (e.g. a reward model) relabels each sampled batch and takes its own
step inside every gradient step. No host syncs, no ``lax.cond`` inside a chunk.

Drivers:
  * ``make_pure_train(env, config)(key)``: init + prefill + all iterations, one traceable
    function (jit it, vmap it over seeds);
  * ``make_train(env, config, progress_fn, ...)(key, resume=False)``: the same ``run`` jitted
    over chunks of ``config.log_every`` env steps with the state donated; between chunks only
    Python: one host sync for metrics, NaN guard, evaluation, checkpoints, ``progress_fn``.

Devices: a 1-D mesh over ``devices`` (default all). The iteration is written per device and
wrapped in ``shard_map``: envs and replay buffer are sharded along the env axis, every
device samples ``batch_size / n`` transitions from its own buffer shard, gradients are
averaged with one ``pmean`` per gradient step, and parameters, optimiser states, alpha and
the RNG key stay replicated (every device applies the same averaged update). The same code
runs on 1 device. Same seed + same devices => same numbers.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from ddhrl.core.checkpoint import Checkpointer, CheckpointError
from ddhrl.core.protocol import Env, State
from ddhrl.sac import buffer as buffer_lib
from ddhrl.sac import timing
from ddhrl.sac.config import SACConfig
from ddhrl.sac.losses import Transition, make_losses
from ddhrl.sac.networks import (
    SACNetworks,
    deterministic_action,
    init_params,
    make_networks,
    sample_action,
)
from ddhrl.sac.wrappers import AutoResetWrapper

DATA_AXIS = "data"
Metrics = dict[str, Any]
ProgressFn = Callable[[int, Mapping[str, float]], None]
LOSS_METRICS = ("critic_loss", "actor_loss", "alpha_loss")
_SAC_METRIC_NAMES = (
    *LOSS_METRICS, "alpha", "q_mean", "entropy", "env_steps", "grad_steps", "buffer_size",
    "episode_reward", "episodes", "sps", "walltime",
)


class NonFiniteError(RuntimeError):
    """Training produced a non-finite loss or parameter; the bad state is never saved."""


class Auxiliary(NamedTuple):
    """A learner trained beside SAC on SAC's replay batches, inside the jitted gradient step
    (e.g. the Commander's discriminator, whose output is the reward).

    ``init(key) -> state``: a pytree, replicated over devices and checkpointed with SAC's.
    ``relabel(state, batch, key) -> batch``: applied to every sampled ``Transition`` batch
    before the SAC losses, e.g. ``batch.replace(reward=...)``, or hindsight goals drawn with
    ``key`` (the env's ``info["achieved"]`` record of each step is ``batch.extras``).
    ``update(state, batch, key) -> (state, metrics)``: one step per SAC gradient step, on the
    relabelled batch; ``metrics`` (scalars) are reported as 'training/<name>'. On several
    devices each sees its own batch shard: average gradients over the axis name passed to
    ``auxiliary_fn``.
    ``sample(buffer, key, shape) -> batch`` (optional): draws the batches in place of uniform
    sampling, for relabelling that needs other stored steps than the sampled one (hindsight
    goals from later in an episode); each device samples its own columns.
    """

    init: Callable[[jax.Array], Any]
    relabel: Callable[[Any, Transition, jax.Array], Transition]
    update: Callable[[Any, Transition, jax.Array], tuple[Any, Mapping[str, jax.Array]]]
    sample: Callable[[buffer_lib.ReplayBuffer, jax.Array, tuple[int, ...]], Transition] | None = (
        None)


def sampler(sample: Callable[[buffer_lib.ReplayBuffer, jax.Array, tuple[int, ...]], Transition]
            ) -> Auxiliary:
    """An ``Auxiliary`` that only draws the batches (``sample``): no state, nothing to train."""
    return Auxiliary(init=lambda key: jnp.zeros(()), relabel=lambda state, batch, key: batch,
                     update=lambda state, batch, key: (state, {}), sample=sample)


AuxiliaryFn = Callable[[str], Auxiliary | None]
EvalFn = Callable[[int, "TrainingState"], Mapping[str, float]]


@flax.struct.dataclass
class Learner:
    """Everything gradient steps change; replicated over devices."""

    actor_params: Any
    actor_opt_state: Any
    critic_params: Any
    target_critic_params: Any
    critic_opt_state: Any
    log_alpha: jax.Array
    alpha_opt_state: Any
    grad_steps: jax.Array
    auxiliary: Any = None  # Auxiliary state, if any


@flax.struct.dataclass
class TrainingState:
    """The full state of a run: resuming from it continues the run exactly."""

    learner: Learner
    env_state: State  # leaves (num_envs, ...), sharded on axis 0
    buffer: buffer_lib.ReplayBuffer | None  # leaves (rows, num_envs, ...), sharded on axis 1
    key: jax.Array
    eval_key: jax.Array
    env_steps: jax.Array  # int32, warm-up included


def _spec_prefix() -> TrainingState:
    """PartitionSpecs of TrainingState as a pytree prefix."""
    return TrainingState(
        learner=P(),
        env_state=P(DATA_AXIS),
        buffer=buffer_lib.ReplayBuffer(
            data=P(None, DATA_AXIS), insert_row=P(), filled_rows=P()
        ),
        key=P(),
        eval_key=P(),
        env_steps=P(),
    )


def _make_optimizer(learning_rate: float, config: SACConfig, gradient_steps: int):
    if config.final_lr_fraction < 1.0:
        learning_rate = optax.linear_schedule(
            learning_rate, learning_rate * config.final_lr_fraction, max(1, gradient_steps)
        )
    adam = optax.adam(learning_rate)
    if config.max_grad_norm is None:
        return adam
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), adam)


def _all_finite(tree) -> jax.Array:
    leaves = jax.tree.leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def _shard_map(fn, mesh: Mesh, out_specs):
    """shard_map over the state; replication of parameters is by construction (every
    update is a pmean), and the multi-device test checks it. Replication *checking* is off
    because its typing API differs between the jax versions we support."""
    return jax.shard_map(
        fn, mesh=mesh, in_specs=(_spec_prefix(),), out_specs=out_specs, check_vma=False
    )


class SAC(NamedTuple):
    """Pure SAC functions for one env + config + mesh (see the module docstring)."""

    config: SACConfig
    networks: SACNetworks
    mesh: Mesh
    env: Env  # the wrapped training env
    init: Callable[[jax.Array], TrainingState]
    init_buffer: Callable[[], buffer_lib.ReplayBuffer]
    prefill: Callable[[TrainingState, int], TrainingState]
    run: Callable[[TrainingState, int], tuple[TrainingState, Metrics]]
    evaluate: Callable[[Any, jax.Array], Metrics]
    shardings: Callable[[TrainingState], TrainingState]

    def prefill_iterations(self, stored_transitions: int) -> int:
        """Iterations of collection needed before ``min_replay_size`` transitions are stored."""
        return _prefill_iterations(self.config, stored_transitions)

    @property
    def total_iterations(self) -> int:
        return _total_iterations(self.config)


def _total_iterations(config: SACConfig) -> int:
    return -(-config.num_timesteps // config.num_envs)


def _prefill_iterations(config: SACConfig, stored_transitions: int) -> int:
    missing = max(0, config.min_replay_size - stored_transitions)
    return -(-missing // config.num_envs)


def make_sac(
    env: Env,
    config: SACConfig,
    *,
    eval_env: Env | None = None,
    devices: Sequence[jax.Device] | None = None,
    auxiliary_fn: AuxiliaryFn | None = None,
) -> SAC:
    """Builds the pure functions of SAC on ``env`` (a Brax-protocol env, unbatched).

    ``auxiliary_fn(axis_name)`` may return an ``Auxiliary`` learner to train alongside.
    """
    devices = list(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    for name in ("num_envs", "batch_size"):
        if getattr(config, name) % n_dev:
            raise ValueError(
                f"SACConfig.{name}={getattr(config, name)} is not divisible by the "
                f"{n_dev} devices"
            )
    mesh = Mesh(np.array(devices), (DATA_AXIS,))
    train_env = AutoResetWrapper(env, config.episode_length)
    eval_env = AutoResetWrapper(env if eval_env is None else eval_env, config.episode_length)

    example = jax.eval_shape(train_env.reset, jax.random.PRNGKey(0))
    clashes = sorted(set(example.metrics) & set(_SAC_METRIC_NAMES))
    if clashes:
        raise ValueError(f"env metric names clash with SAC's training metrics: {clashes}")
    auxiliary = None if auxiliary_fn is None else auxiliary_fn(DATA_AXIS)
    obs_shape = tuple(example.obs.shape)
    obs_dtype = example.obs.dtype
    action_size = int(env.action_size)
    networks = make_networks(obs_shape, action_size, config, getattr(env, "features", None),
                             getattr(env, "action_head", None),
                             getattr(env, "critic_interaction", None))
    actor_critic_loss_fn, alpha_loss_fn = make_losses(networks, config)
    # Iterations after the prefill each take ``updates_per_step`` gradient steps.
    iterations = _total_iterations(config) - _prefill_iterations(config, 0)
    gradient_steps = iterations * config.updates_per_step
    actor_opt = _make_optimizer(config.actor_lr, config, gradient_steps)
    critic_opt = _make_optimizer(config.critic_lr, config, gradient_steps)
    alpha_opt = optax.adam(config.alpha_lr)

    rows = config.replay_size // config.num_envs
    sample = buffer_lib.sample if auxiliary is None or auxiliary.sample is None else (
        auxiliary.sample)
    local_batch = config.batch_size // n_dev
    transition_example = Transition(
        obs=jnp.zeros(obs_shape, obs_dtype),
        action=jnp.zeros((action_size,), jnp.float32),
        reward=jnp.zeros((), jnp.float32),
        discount=jnp.zeros((), jnp.float32),
        next_obs=jnp.zeros(obs_shape, obs_dtype),
        extras=jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), example.info.get("achieved")),
    )

    def init_buffer() -> buffer_lib.ReplayBuffer:
        return buffer_lib.init(transition_example, rows, config.num_envs)

    def init(key: jax.Array) -> TrainingState:
        key_params, key_env, key_run, key_eval, key_aux = jax.random.split(key, 5)
        actor_params, critic_params = init_params(networks, key_params, obs_dtype)
        log_alpha = jnp.asarray(math.log(config.init_alpha), jnp.float32)
        learner = Learner(
            actor_params=actor_params,
            actor_opt_state=actor_opt.init(actor_params),
            critic_params=critic_params,
            target_critic_params=critic_params,
            critic_opt_state=critic_opt.init(critic_params),
            log_alpha=log_alpha,
            alpha_opt_state=alpha_opt.init(log_alpha),
            grad_steps=jnp.zeros((), jnp.int32),
            auxiliary=None if auxiliary is None else auxiliary.init(key_aux),
        )
        env_state = jax.vmap(train_env.reset)(jax.random.split(key_env, config.num_envs))
        return TrainingState(
            learner=learner,
            env_state=env_state,
            buffer=init_buffer(),
            key=key_run,
            eval_key=key_eval,
            env_steps=jnp.zeros((), jnp.int32),
        )

    # ---- per-device code (runs inside shard_map) ---------------------------------------

    def device_key(key: jax.Array) -> jax.Array:
        return jax.random.fold_in(key, jax.lax.axis_index(DATA_AXIS))

    def collect(actor_params, env_state: State, buffer, key):
        """One env step of this device's envs with the current policy, stored in the buffer."""
        loc, scale = networks.actor.apply(actor_params, env_state.obs)
        action, _ = sample_action(loc, scale, key)
        next_state = jax.vmap(train_env.step)(env_state, action)
        terminal = next_state.done * (1 - next_state.info["truncation"])
        transition = Transition(
            obs=env_state.obs,
            action=action,
            reward=next_state.reward,
            discount=1 - terminal,
            next_obs=next_state.info["final_obs"],
            extras=next_state.info.get("achieved"),
        )
        finished_return = env_state.info["episode_return"] + next_state.reward
        done = next_state.done
        episodes = {  # sums over finished episodes; env metrics at their last step
            "count": jnp.sum(done),
            "return": jnp.sum(done * finished_return),
            "metrics": {k: jnp.sum(done * v) for k, v in next_state.metrics.items()},
        }
        return next_state, buffer_lib.insert(buffer, transition), episodes

    def gradient_step(learner: Learner, batch_and_key):
        batch, key = batch_and_key
        key, key_aux = jax.random.split(key)
        if auxiliary is not None:  # a key of its own, leaving the update's stream as it was
            batch = auxiliary.relabel(learner.auxiliary, batch, jax.random.fold_in(key_aux, 1))
        alpha = jnp.exp(learner.log_alpha)
        (_, aux), (critic_grads, actor_grads) = jax.value_and_grad(
            actor_critic_loss_fn, argnums=(0, 1), has_aux=True
        )(
            learner.critic_params, learner.actor_params, learner.target_critic_params, alpha,
            batch, key,
        )
        alpha_loss, alpha_grad = jax.value_and_grad(alpha_loss_fn)(learner.log_alpha, aux.log_prob)
        # Local gradients (shard_map without replication checking does not psum them
        # implicitly); their mean is the gradient of the global batch.
        critic_grads, actor_grads, alpha_grad = jax.lax.pmean(
            (critic_grads, actor_grads, alpha_grad), DATA_AXIS
        )

        updates, critic_opt_state = critic_opt.update(
            critic_grads, learner.critic_opt_state, learner.critic_params
        )
        new_critic_params = optax.apply_updates(learner.critic_params, updates)
        updates, actor_opt_state = actor_opt.update(
            actor_grads, learner.actor_opt_state, learner.actor_params
        )
        new_actor_params = optax.apply_updates(learner.actor_params, updates)
        updates, alpha_opt_state = alpha_opt.update(alpha_grad, learner.alpha_opt_state)
        new_log_alpha = optax.apply_updates(learner.log_alpha, updates)
        new_target = jax.tree.map(
            lambda t, q: t + config.tau * (q - t), learner.target_critic_params, new_critic_params
        )
        metrics = {
            "critic_loss": aux.critic_loss,
            "actor_loss": aux.actor_loss,
            "alpha_loss": alpha_loss,
            "alpha": alpha,
            "q_mean": aux.q_mean,
            "entropy": -jnp.mean(aux.log_prob),
        }
        auxiliary_state = learner.auxiliary
        if auxiliary is not None:
            auxiliary_state, auxiliary_metrics = auxiliary.update(auxiliary_state, batch, key_aux)
            clashes = sorted(set(auxiliary_metrics) & set(_SAC_METRIC_NAMES))
            if clashes:
                raise ValueError(f"auxiliary metric names clash with SAC's: {clashes}")
            metrics |= auxiliary_metrics
        return Learner(
            actor_params=new_actor_params,
            actor_opt_state=actor_opt_state,
            critic_params=new_critic_params,
            target_critic_params=new_target,
            critic_opt_state=critic_opt_state,
            log_alpha=new_log_alpha,
            alpha_opt_state=alpha_opt_state,
            grad_steps=learner.grad_steps + 1,
            auxiliary=auxiliary_state,
        ), metrics

    def iteration(state: TrainingState, _=None):
        key, key_act, key_sample, key_update = jax.random.split(state.key, 4)
        env_state, buffer, episodes = collect(
            state.learner.actor_params, state.env_state, state.buffer, device_key(key_act)
        )
        batches = sample(buffer, device_key(key_sample), (config.updates_per_step, local_batch))
        update_keys = jax.random.split(device_key(key_update), config.updates_per_step)
        learner, metrics = jax.lax.scan(gradient_step, state.learner, (batches, update_keys))
        metrics = {k: jnp.mean(v) for k, v in metrics.items()} | {"episodes": episodes}
        new_state = state.replace(
            learner=learner,
            env_state=env_state,
            buffer=buffer,
            key=key,
            env_steps=state.env_steps + config.num_envs,
        )
        return new_state, metrics

    def prefill_local(state: TrainingState, num_iterations: int) -> TrainingState:
        def body(state: TrainingState, _):
            key, key_act = jax.random.split(state.key)
            env_state, buffer, _ = collect(
                state.learner.actor_params, state.env_state, state.buffer, device_key(key_act)
            )
            return state.replace(
                env_state=env_state,
                buffer=buffer,
                key=key,
                env_steps=state.env_steps + config.num_envs,
            ), None

        return jax.lax.scan(body, state, length=num_iterations)[0]

    def run_local(state: TrainingState, num_iterations: int):
        state, metrics = jax.lax.scan(iteration, state, length=num_iterations)
        episodes = jax.lax.psum(jax.tree.map(jnp.sum, metrics.pop("episodes")), DATA_AXIS)
        means = jax.lax.pmean({k: jnp.mean(v) for k, v in metrics.items()}, DATA_AXIS)
        summary = means | {"episodes": episodes}
        summary["finite"] = _all_finite(
            (state.learner, [means[k] for k in LOSS_METRICS])
        )
        summary["env_steps"] = state.env_steps
        summary["grad_steps"] = state.learner.grad_steps
        summary["buffer_size"] = buffer_lib.size(state.buffer)
        return state, summary

    specs = _spec_prefix()

    def prefill(state: TrainingState, num_iterations: int) -> TrainingState:
        if num_iterations == 0:
            return state
        local = partial(prefill_local, num_iterations=num_iterations)
        return _shard_map(local, mesh, specs)(state)

    def run(state: TrainingState, num_iterations: int) -> tuple[TrainingState, Metrics]:
        local = partial(run_local, num_iterations=num_iterations)
        return _shard_map(local, mesh, (specs, P()))(state)

    def evaluate(actor_params, key: jax.Array) -> Metrics:
        """One episode per eval env with the deterministic policy; Brax's 'eval/' keys."""
        states = jax.vmap(eval_env.reset)(jax.random.split(key, config.num_eval_envs))
        zeros = jnp.zeros((config.num_eval_envs,), jnp.float32)

        def body(carry, _):
            state, active, episode_return, length = carry
            loc, _ = networks.actor.apply(actor_params, state.obs)
            next_state = jax.vmap(eval_env.step)(state, deterministic_action(loc))
            episode_return = episode_return + active * next_state.reward
            length = length + active
            active = active * (1 - next_state.done)
            return (next_state, active, episode_return, length), None

        carry = (states, jnp.ones_like(zeros), zeros, zeros)
        _, _, episode_return, length = jax.lax.scan(body, carry, length=config.episode_length)[0]
        return {
            "eval/episode_reward": jnp.mean(episode_return),
            "eval/episode_reward_std": jnp.std(episode_return),
            "eval/avg_episode_length": jnp.mean(length),
        }

    def shardings(state_like: TrainingState) -> TrainingState:
        """NamedShardings for every leaf of a TrainingState-shaped tree."""
        prefix = specs if state_like.buffer is not None else specs.replace(buffer=None)
        return jax.tree.map(
            lambda spec, sub: jax.tree.map(lambda _: NamedSharding(mesh, spec), sub),
            prefix,
            state_like,
            is_leaf=lambda x: isinstance(x, P),
        )

    return SAC(
        config=config,
        networks=networks,
        mesh=mesh,
        env=train_env,
        init=init,
        init_buffer=init_buffer,
        prefill=prefill,
        run=run,
        evaluate=evaluate,
        shardings=shardings,
    )


def make_pure_train(
    env: Env,
    config: SACConfig,
    *,
    devices: Sequence[jax.Device] | None = None,
    auxiliary_fn: AuxiliaryFn | None = None,
) -> Callable[[jax.Array], tuple[TrainingState, Metrics]]:
    """``train(key) -> (state, metrics)``: the whole run as one traceable function.

    ``metrics`` are the means over all training iterations; ``metrics["episodes"]`` holds
    sums over the finished episodes (``count``, ``return``, env ``metrics`` at their last
    step). ``jax.jit(train)`` compiles it once; ``jax.vmap(train)`` trains several seeds.
    """
    sac = make_sac(env, config, devices=devices, auxiliary_fn=auxiliary_fn)

    def train(key: jax.Array) -> tuple[TrainingState, Metrics]:
        state = sac.prefill(sac.init(key), sac.prefill_iterations(0))
        return sac.run(state, sac.total_iterations - sac.prefill_iterations(0))

    return train


class TrainResult(NamedTuple):
    state: TrainingState
    metrics: Metrics  # the last progress_fn metrics
    sac: SAC


def training_metrics(summary: Mapping[str, Any], seconds: float, steps: int) -> Metrics:
    """Host-side 'training/...' metrics of one chunk's device summary."""
    metrics = {
        f"training/{k}": float(v) for k, v in summary.items() if k not in ("finite", "episodes")
    }
    episodes = summary["episodes"]
    count = float(episodes["count"])
    if count > 0:
        metrics["training/episode_reward"] = float(episodes["return"]) / count
        metrics |= {f"training/{k}": float(v) / count for k, v in episodes["metrics"].items()}
    metrics["training/episodes"] = count
    metrics["training/sps"] = steps / seconds
    return metrics


def _non_finite_message(summary: Mapping[str, Any], step: int, checkpointer) -> str:
    bad = [k for k in LOSS_METRICS if not np.isfinite(summary[k])] or ["parameters"]
    if checkpointer is None:
        kept = "no checkpointing configured"
    elif checkpointer.latest_step() is None:
        kept = f"no checkpoint saved yet in {checkpointer.directory}"
    else:
        kept = (
            f"last good checkpoint: step {checkpointer.latest_step()} in "
            f"{checkpointer.directory}"
        )
    return f"non-finite {', '.join(bad)} in the chunk ending at env step {step}; {kept}"


def make_train(
    env: Env,
    config: SACConfig,
    progress_fn: ProgressFn | None = None,
    *,
    eval_env: Env | None = None,
    devices: Sequence[jax.Device] | None = None,
    checkpointer: Checkpointer | None = None,
    save_replay: bool = True,
    auxiliary_fn: AuxiliaryFn | None = None,
    on_eval: Callable[[SAC], EvalFn] | None = None,
    on_restore: Callable[[int], None] | None = None,
) -> Callable[..., TrainResult]:
    """Returns ``train(key, resume=False) -> TrainResult``, the chunked driver.

    Chunks are all ``config.log_every // config.num_envs`` iterations long (one compile);
    like Brax, training stops at the first chunk end at or past ``config.num_timesteps``.
    After every chunk: ``progress_fn(env_steps, metrics)``
    with 'training/...' keys (plus 'eval/...' keys every ``config.eval_every`` steps and at
    the end), then ``checkpointer.save`` (which keeps its own cadence; the final state is
    always saved). ``on_eval(sac)`` (called once, with the ``SAC`` built here: its networks)
    returns ``hook(env_steps, state)``, whose metrics (e.g. 'eval/...') join each
    evaluation's. A non-finite loss or parameter raises ``NonFiniteError`` before anything
    is saved. ``resume=True`` restores the newest readable checkpoint (RNG included, so
    ``key`` is unused; ``Checkpointer.restore_newest``), tells ``on_restore(step)``, and
    continues to ``config.num_timesteps``; without the replay buffer in the
    checkpoint (``save_replay=False``) it refills ``min_replay_size`` transitions first.
    ``time_limit`` (seconds of this call) ends training early at the first chunk end past it,
    evaluated and checkpointed like the last one, so that ``resume=True`` continues it (runs
    longer than a job's time limit, in chunks). ``stop()`` returning True (e.g. after a
    SIGTERM) ends training the same way.
    """
    sac = make_sac(env, config, eval_env=eval_env, devices=devices, auxiliary_fn=auxiliary_fn)
    eval_hook = None if on_eval is None else on_eval(sac)
    progress_fn = progress_fn or (lambda step, metrics: None)
    iterations_per_chunk = max(1, config.log_every // config.num_envs)
    abstract = jax.eval_shape(sac.init, jax.random.PRNGKey(0))
    state_shardings = sac.shardings(abstract)
    init_fn = jax.jit(sac.init, out_shardings=state_shardings)
    buffer_fn = jax.jit(sac.init_buffer, out_shardings=state_shardings.buffer)
    prefill_fn = jax.jit(sac.prefill, static_argnums=1, donate_argnums=0)
    run_fn = jax.jit(sac.run, static_argnums=1, donate_argnums=0)
    evaluate_fn = jax.jit(sac.evaluate)

    def checkpoint_items(state: TrainingState) -> dict[str, Any]:
        items = {"state": state.replace(buffer=None)}
        if save_replay:
            items["replay"] = state.buffer
        return items

    def restore() -> TrainingState:
        targets = {
            "state": jax.tree.map(
                lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s),
                abstract.replace(buffer=None),
                sac.shardings(abstract.replace(buffer=None)),
            ),
            "replay": jax.tree.map(
                lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s),
                abstract.buffer,
                state_shardings.buffer,
            ),
        }
        step, restored = checkpointer.restore_newest(targets, optional=("replay",))
        if on_restore is not None:
            on_restore(step)
        replay = restored.get("replay")
        return restored["state"].replace(buffer=buffer_fn() if replay is None else replay)

    def train(key: jax.Array, resume: bool = False, time_limit: float | None = None,
              stop: Callable[[], bool] | None = None,
              trace_dir: str | os.PathLike | None = None) -> TrainResult:
        deadline = None if time_limit is None else time.monotonic() + time_limit
        timer = timing.PhaseTimer()
        if checkpointer is not None and not resume and checkpointer.latest_step() is not None:
            raise CheckpointError(
                f"{checkpointer.directory} already holds checkpoints up to step "
                f"{checkpointer.latest_step()}; pass resume=True or use a new directory"
            )
        with timer.phase("startup"):
            if resume:
                if checkpointer is None or checkpointer.latest_step() is None:
                    where = ("no checkpointer given" if checkpointer is None
                             else checkpointer.directory)
                    raise CheckpointError(
                        f"resume=True but there is no checkpoint to resume ({where})")
                state = restore()
            else:
                state = init_fn(key)
            stored = int(buffer_lib.size(state.buffer))
            state = prefill_fn(state, sac.prefill_iterations(stored))
            step = int(state.env_steps)
        last_eval = step // config.eval_every
        walltime = 0.0
        metrics: Metrics = {}
        chunk = 0
        while step < config.num_timesteps:
            # The second chunk is the first without compilation: the one worth a trace.
            tracing = trace_dir is not None and chunk == 1
            with timer.phase("train"), (jax.profiler.trace(trace_dir) if tracing
                                        else contextlib.nullcontext()):
                start = time.perf_counter()
                state, summary = run_fn(state, iterations_per_chunk)
                summary = jax.device_get(summary)
                seconds = time.perf_counter() - start
            chunk += 1
            walltime += seconds
            step = int(summary["env_steps"])
            if not summary["finite"]:
                raise NonFiniteError(_non_finite_message(summary, step, checkpointer))
            metrics = training_metrics(summary, seconds, iterations_per_chunk * config.num_envs)
            metrics["training/walltime"] = walltime
            out_of_time = (deadline is not None and time.monotonic() >= deadline) or (
                stop is not None and stop()
            )
            done = step >= config.num_timesteps or out_of_time
            if done or step // config.eval_every > last_eval:
                last_eval = step // config.eval_every
                with timer.phase("eval"):
                    eval_key = jax.random.fold_in(state.eval_key, step)
                    evaluation = evaluate_fn(state.learner.actor_params, eval_key)
                    metrics |= {k: float(v) for k, v in evaluation.items()}
                    if eval_hook is not None:
                        metrics |= {k: float(v) for k, v in eval_hook(step, state).items()}
            metrics |= timer.metrics()
            with timer.phase("log"):
                progress_fn(step, metrics)
            if checkpointer is not None:
                with timer.phase("checkpoint"):
                    checkpointer.save(step, checkpoint_items(state), force=done)
            if out_of_time:
                break
        if trace_dir is not None and chunk < 2:
            print(f"trace: training ended after {chunk} chunk(s), before a second one to trace; "
                  f"nothing written to {trace_dir}", file=sys.stderr)
        # The returned metrics' times include the last log and checkpoint.
        return TrainResult(state=state, metrics=metrics | timer.metrics(), sac=sac)

    return train
