"""Time limit + auto-reset for one (unbatched) env, keeping what off-policy learning needs.

Brax's ``EpisodeWrapper`` + ``AutoResetWrapper`` replace the observation of a finished
episode by the reset observation, so its SAC cannot bootstrap a truncated transition and
masks it out of the critic loss; its reset also replays each env slot's FIRST initial state
forever. Here instead:

  * ``info["final_obs"]`` keeps the observation the last action actually led to, so a
    truncated transition is bootstrapped from it (discount = 1 - termination);
  * ``info["achieved"]``, where the env records what a step achieved (for hindsight
    relabelling, ``Transition.extras``), stays the step's own, not the reset's;
  * every finished episode restarts from ``env.reset`` with a fresh key (goals, targets and
    initial states keep being resampled). The reset is computed every step and selected
    where done, which costs one ``reset`` per step; cheap for our envs, and the Stroker's
    episodes are one step long anyway.

Conventions (ddhrl.core.protocol): ``done`` = termination OR truncation, ``info["truncation"]`` =
truncation only. An inner env may truncate by itself (``info["truncation"] = 1``); the time
limit ``episode_length`` truncates too. ``info["episode_return"]``/``["episode_length"]`` are
the running sums of the episode in progress (zero right after a reset).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddhrl.core.protocol import Env, State, Wrapper

_OWN_KEYS = ("steps", "reset_key", "final_obs", "episode_return", "episode_length")


def _select(done: jax.Array, on_done, otherwise):
    def pick(a, b):
        return jnp.where(jnp.reshape(done, done.shape + (1,) * (a.ndim - done.ndim)), a, b)

    return jax.tree.map(pick, on_done, otherwise)


def _strongly_typed(x: jax.Array) -> jax.Array:
    if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
        return x
    return jnp.asarray(x).astype(x.dtype)


def _structure_error(what: str, reset_tree, step_tree) -> ValueError:
    return ValueError(
        f"env.reset and env.step return different {what} structures "
        f"({jax.tree.structure(reset_tree)} vs {jax.tree.structure(step_tree)}); auto-reset "
        "needs them equal"
    )


class AutoResetWrapper(Wrapper):
    """Time limit ``episode_length`` and fresh auto-reset; see the module docstring."""

    def __init__(self, env: Env, episode_length: int):
        super().__init__(env)
        if episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}")
        self.episode_length = episode_length

    def reset(self, rng: jax.Array) -> State:
        key_env, key_next = jax.random.split(rng)
        state = self.env.reset(key_env)
        zero = jnp.zeros_like(state.reward)
        info = dict(state.info)
        info.update(
            truncation=zero,
            steps=jnp.zeros((), jnp.int32),
            reset_key=key_next,
            final_obs=state.obs,
            episode_return=zero,
            episode_length=jnp.zeros((), jnp.int32),
        )
        # Strong dtypes: a weakly typed reset value (e.g. ``jnp.array(0.0)``) would differ in
        # type from what ``step`` returns and make every jitted chunk compile twice.
        return jax.tree.map(_strongly_typed, state.replace(info=info))

    def step(self, state: State, action: jax.Array) -> State:
        info = dict(state.info)
        own = {k: info.pop(k) for k in _OWN_KEYS}
        info["truncation"] = jnp.zeros_like(state.reward)
        stepped = self.env.step(state.replace(info=info), action)

        inner_truncation = stepped.info.get("truncation", jnp.zeros_like(stepped.reward))
        terminal = stepped.done * (1 - inner_truncation)
        steps = own["steps"] + 1
        done = jnp.where(steps >= self.episode_length, jnp.ones_like(stepped.done), stepped.done)
        truncation = done * (1 - terminal)

        key_reset, key_next = jax.random.split(own["reset_key"])
        fresh = self.env.reset(key_reset)
        fresh_info = {**fresh.info, "truncation": truncation}
        stepped_info = {**stepped.info, "truncation": truncation}
        pairs = (
            ("obs", fresh.obs, stepped.obs),
            ("pipeline_state", fresh.pipeline_state, stepped.pipeline_state),
            ("info", fresh_info, stepped_info),
        )
        for what, a, b in pairs:
            if jax.tree.structure(a) != jax.tree.structure(b):
                raise _structure_error(what, a, b)

        episode_return = own["episode_return"] + stepped.reward
        episode_length = own["episode_length"] + 1
        info = _select(done, fresh_info, stepped_info)
        if "achieved" in stepped_info:  # the step's own record, not the reset's
            info["achieved"] = stepped_info["achieved"]
        info.update(
            steps=jnp.where(done, 0, steps),
            reset_key=key_next,
            final_obs=stepped.obs,
            episode_return=jnp.where(done, 0, episode_return),
            episode_length=jnp.where(done, 0, episode_length),
        )
        return stepped.replace(
            obs=_select(done, fresh.obs, stepped.obs),
            pipeline_state=_select(done, fresh.pipeline_state, stepped.pipeline_state),
            info=info,
            done=done,
        )
