"""Hindsight relabelling of strokes (HER, Andrychowicz et al. 2017): a stroke that missed its
goal is a stroke that hit another one.

A Stroker transition ``(q, goal, dq) -> reached tip`` is also a valid transition for the goal
that would have asked for the tip it reached: the Commander action ``(down, dx, dy)`` whose end
point is the reached tip's xy (the inverse of ``ddhrl.core.canvas.stroke_end`` from the
stroke's start) and whose pen flag is the nearer of the two heights a goal asks for. Its
reward is Eq. 2 recomputed for that goal from what the env recorded (``info["achieved"]``: the
stroke's start tip, reached tip and pen angles), exactly as the env scores a stroke. With the
discount 0 of the paper's one-step episodes nothing else changes.

No demonstration and no kinematics enter: the reached tip is what the simulator measured, the
goal's geometry is the Commander's canvas, and the policy still sees joint angles and goal.
What relabelling adds is data where an action hit its goal, the top of Eq. 2's cone, which a
critic fitted only to misses must otherwise extrapolate to. A goal the reached tip cannot be
(outside the stroke square or the canvas, a non-finite stroke) leaves its transition as it was.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddhrl.sac import Auxiliary
from ddhrl.sac.losses import Transition
from ddhrl.stroker import arms, robot
from ddhrl.stroker.config import StrokerConfig
from ddhrl.stroker.env import combine_reward, goal_position, reward_terms


def hindsight_goal(start_tip: jax.Array, reached: jax.Array, down_draw: jax.Array,
                   config: StrokerConfig) -> tuple[jax.Array, jax.Array]:
    """``(goal (3,), valid ())``: the Commander action whose target is ``reached`` from
    ``start_tip`` in xy, its pen flag the nearer goal height; ``down_draw`` in [0, 1) places the
    flag's value inside its half of [0, 1]. ``valid`` where such a goal exists."""
    n, m, arm = config.canvas_px, config.metres_per_px, robot.of(config)
    start_px = arm.world_to_canvas(start_tip[:2], n, m)
    end_px = arm.world_to_canvas(reached[:2], n, m)
    offset = (end_px - start_px) / config.half_size_px
    dx, dy = 0.5 * (offset[0] + 1.0), 0.5 * (1.0 - offset[1])
    z_down = arms.SURFACE_Z - config.press_depth
    z_up = arms.SURFACE_Z + config.lift_height
    down = jnp.abs(reached[2] - z_down) < jnp.abs(reached[2] - z_up)
    flag = jnp.where(down, 1.0 - 0.5 * down_draw, 0.5 * down_draw)
    goal = jnp.stack([flag, dx, dy])
    inside = jnp.all((end_px >= 0.0) & (end_px <= n))
    valid = (jnp.all((goal[1:] >= 0.0) & (goal[1:] <= 1.0)) & inside
             & jnp.all(jnp.isfinite(start_tip)) & jnp.all(jnp.isfinite(reached)))
    return goal, valid


def relabel(batch: Transition, key: jax.Array, config: StrokerConfig,
            fraction: float) -> Transition:
    """``batch`` with about ``fraction`` of its transitions (those with a valid hindsight goal)
    given the goal their stroke reached and Eq. 2's reward for it."""
    record = batch.extras
    start, reached, angles = record[..., :3], record[..., 3:6], record[..., 6:8]
    key_pick, key_flag = jax.random.split(key)
    shape = batch.reward.shape
    goal, valid = jax.vmap(hindsight_goal, in_axes=(0, 0, 0, None))(
        start.reshape(-1, 3), reached.reshape(-1, 3),
        jax.random.uniform(key_flag, (batch.reward.size,)), config)
    goal_tip = jax.vmap(goal_position, in_axes=(0, 0, None))(start.reshape(-1, 3), goal, config)
    terms = jax.vmap(reward_terms, in_axes=(0, 0, 0, 0, None))(
        goal_tip, start.reshape(-1, 3), reached.reshape(-1, 3), angles.reshape(-1, 2), config)
    reward = combine_reward(terms, config.reward_scales).reshape(shape)
    pick = ((jax.random.uniform(key_pick, shape) < fraction) & valid.reshape(shape)
            & jnp.isfinite(reward))
    obs = batch.obs.at[..., config.goal_slice].set(goal.reshape(*shape, 3).astype(batch.obs.dtype))
    return batch.replace(obs=jnp.where(pick[..., None], obs, batch.obs),
                         reward=jnp.where(pick, reward, batch.reward))


def auxiliary(config: StrokerConfig, fraction: float) -> Auxiliary:
    """Hindsight relabelling as SAC's batch hook: no state, nothing to train."""
    return Auxiliary(
        init=lambda key: jnp.zeros(()),
        relabel=lambda state, batch, key: relabel(batch, key, config, fraction),
        update=lambda state, batch, key: (state, {}),
    )
