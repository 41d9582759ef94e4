"""Test-time refinement of a sketch plan by gradient descent through the canvas.

A plan is ``T`` policy actions ``(T, 3)`` in ``[-1, 1]`` (``CommanderEnv.step``'s): pen-down
where ``action[0] > 0``, the end point inside the stroke square around the pen. ``draw_plan``
replays it as ``CommanderEnv.advance`` does (the same canvas up to float rounding).
``refine_plan`` optimises it with Adam through ``ddhrl.core.canvas`` inside the action space: the
actions are ``tanh`` of free parameters (so end points never leave the square), and the
pen-down flag is relaxed to ``sigmoid(sharpness * action[0])`` with the sharpness annealed
geometrically from ``sharpness[0]`` to ``sharpness[1]``. The loss is the squared rel-L2 of the
relaxed canvas plus that after a Gaussian blur (the blur widens the basin of a thin line); the
plan returned is the best iterate by the env's measure, rel-L2 of the hard canvas, the initial
plan included, so refinement never makes the plan's own canvas worse than the initial plan's.

That is no promise about the sketch the policy draws unrefined: deployed, the policy acts
closed loop, each stroke on its canvas as the arm left it, while a plan is open loop, so a plan
refined for a few steps can be worse than the policy's own sketch. In deployment
(``ddhrl.deploy.rollout``) the Commander also plans its whole sketch on its imaginary canvas, the
plan is refined, and the Stroker tracks the plan's end points: each stroke's goal is the offset from
where the pen is (the synced tip) to the planned end, clipped into the stroke square, so the
Stroker's errors do not accumulate along the plan. The rollout keeps, per target, whichever of
that sketch and the unrefined closed-loop one left ink closer to the target in simulation
(``rollout.choose_sketch``): so refinement never makes a deployed sketch worse, and as the
choice is made before any paper is drawn, a real arm draws the kept sketch once.

The arm does not ink a stroke as the Commander's canvas does: its pen lands part way along a
pen-down stroke after a pen-up one and lifts part way along a pen-up one after a pen-down one.
``landing`` and ``lifting`` make the refinement draw so (``ddhrl.deploy.deployer.with_ink_timing``
measures them on the arm), or the refined plan is optimised for ink the arm never lays.

``refine_stroke`` is the one-stroke, closed-loop counterpart: it moves the end point of a single
pen-down action (its pen-down flag held) to lower the loss of the canvas right after that
stroke. Unlike a refined plan, the corrected action depends only on the state the stroke starts
from, so a policy can be fitted to it (``ddhrl.commander.head``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

from ddhrl.commander.config import CommanderConfig
from ddhrl.commander.env import paper_action
from ddhrl.core import canvas
from ddhrl.core.quality import gaussian_blur, relative_l2

EDGE = 1.0 - 1e-4
"""Actions are kept this far inside ``[-1, 1]`` so that ``arctanh`` stays finite."""


@dataclasses.dataclass(frozen=True)
class RefineConfig:
    steps: int = 300
    """Adam steps per plan; 0 returns the plan unchanged."""
    learning_rate: float = 0.03
    """On the free parameters (``arctanh`` of the actions)."""
    blur_sigma: float = 1.0
    """Pixels: the loss's blurred term."""
    sharpness: tuple[float, float] = (4.0, 40.0)
    """The relaxed pen-down's slope, first and last step."""
    landing: float = 0.0
    """Share of a pen-down stroke after a pen-up one that the arm's pen is still in the air:
    such a stroke inks only its last ``1 - landing`` (``ink_timing`` measures it; 0: the
    Commander's canvas, which inks every pen-down stroke whole)."""
    lifting: float = 0.0
    """Share of a pen-up stroke after a pen-down one that the pen still touches the paper: such
    a stroke inks its first ``lifting``."""

    def __post_init__(self):
        if self.steps < 0:
            raise ValueError(f"RefineConfig.steps must be >= 0, got {self.steps}")
        if not self.learning_rate > 0 or not self.blur_sigma > 0:
            raise ValueError("RefineConfig.learning_rate and blur_sigma must be > 0")
        if not (0 <= self.landing < 1 and 0 <= self.lifting < 1):
            raise ValueError(f"RefineConfig.landing and lifting must be in [0, 1), got "
                             f"{self.landing}, {self.lifting}")
        if not 0 < self.sharpness[0] <= self.sharpness[1]:
            raise ValueError(f"RefineConfig.sharpness must be 0 < first <= last, got "
                             f"{self.sharpness}")


def sketch_loss(target: jax.Array, blur_sigma: float, blur_weight: float = 1.0):
    """``loss(drawn) -> scalar``: the squared rel-L2 of a canvas ``drawn`` to ``target`` plus
    ``blur_weight`` times that after a Gaussian blur of ``blur_sigma`` pixels (the module doc's
    loss); the target's blur and norms are computed once."""
    blurred_target = gaussian_blur(target, blur_sigma)
    norm, blurred_norm = jnp.sum(target**2), jnp.sum(blurred_target**2)

    def loss(drawn):
        blurred = gaussian_blur(drawn, blur_sigma)
        return (jnp.sum((drawn - target) ** 2) / norm
                + blur_weight * (jnp.sum((blurred - blurred_target) ** 2) / blurred_norm))

    return loss


def draw_plan(env: CommanderConfig, pen: jax.Array, actions: jax.Array,
              sharpness: jax.Array | None = None, landing: float = 0.0,
              lifting: float = 0.0) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(canvas, ends (T, 2), downs (T,))`` of ``actions`` from ``pen`` (pen up before the
    first stroke): the env's hard pen-down, or with ``sharpness`` the relaxed one (for
    gradients). ``landing`` and ``lifting`` (``RefineConfig``'s) ink a stroke as the arm does
    at a pen-down or pen-up change; both 0 draw as ``CommanderEnv.advance`` does."""
    def stroke(at, action):
        end, down = canvas.stroke_end(at, paper_action(action), env.half_size, env.shape)
        if sharpness is not None:
            down = jax.nn.sigmoid(sharpness * action[0])
        return end, (at, end, down)

    pen = jnp.asarray(pen, jnp.float32)
    _, (starts, ends, downs) = jax.lax.scan(stroke, pen, actions)
    # Only the pen's path is sequential: the strokes' ink composites in any order, so it is
    # drawn for all strokes at once, each on the few pixels it can reach (a scan over strokes
    # on the whole canvas costs several times more, its gradient most).
    origins, t, distance = jax.vmap(canvas.stroke_window, in_axes=(0, 0, None, None, None))(
        starts, ends, env.half_size, env.pen_width, env.shape)
    down = downs[:, None, None]
    before = jnp.concatenate([jnp.zeros((1,)), downs[:-1]])[:, None, None]
    # All of a stroke's ink after a pen-down stroke, from ``landing`` on after a pen-up one,
    # until ``lifting`` on a pen-up stroke after a pen-down one; relaxed flags blend the same.
    weight = (down * before + down * (1.0 - before) * (t >= landing)
              + (1.0 - down) * before * (t < lifting))
    alphas = weight * canvas.coverage(distance, env.pen_width)
    return canvas.overlay_windows(origins, alphas, env.shape), ends, downs


def refine_plan(env: CommanderConfig, config: RefineConfig, target: jax.Array, pen: jax.Array,
                actions: jax.Array) -> jax.Array:
    """The refined plan of ``actions`` for ``target`` from ``pen`` (see the module doc)."""
    actions = jnp.asarray(actions, jnp.float32)
    if config.steps == 0:
        return actions
    sketch = sketch_loss(target, config.blur_sigma)
    first, last = config.sharpness
    sharpness = first * (last / first) ** (jnp.arange(config.steps) / max(config.steps - 1, 1))

    def loss(params, k):
        return sketch(draw_plan(env, pen, jnp.tanh(params), k, config.landing,
                                config.lifting)[0])

    def hard_score(plan):
        return relative_l2(draw_plan(env, pen, plan, None, config.landing, config.lifting)[0],
                           target)

    optimiser = optax.adam(config.learning_rate)

    def step(carry, k):
        params, opt_state, best, best_score = carry
        grads = jax.grad(loss)(params, k)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        candidate = jnp.clip(jnp.tanh(params), -1.0, 1.0)
        score = hard_score(candidate)
        best = jnp.where(score < best_score, candidate, best)
        return (params, opt_state, best, jnp.minimum(score, best_score)), None

    params = jnp.arctanh(jnp.clip(actions, -EDGE, EDGE))
    carry = (params, optimiser.init(params), actions, hard_score(actions))
    (_, _, best, _), _ = jax.lax.scan(step, carry, sharpness)
    return best


def refine_stroke(env: CommanderConfig, config: RefineConfig, canvas_: jax.Array,
                  pen: jax.Array, target: jax.Array, action: jax.Array) -> jax.Array:
    """``action`` with its end point moved by ``config.steps`` Adam steps on the loss of the
    canvas after that stroke alone (the module doc's loss; ``sharpness``, ``landing`` and
    ``lifting`` unused): the best iterate by the stroke's hard squared error, the action itself
    included, so the stroke never leaves the target further. A pen-up action, which inks
    nothing, is returned as it is."""
    action = jnp.asarray(action, jnp.float32)
    if config.steps == 0:
        return action
    down = (action[0] > 0).astype(jnp.float32)
    sketch = sketch_loss(target, config.blur_sigma)

    def draw(end_action):
        end, _ = canvas.stroke_end(pen, paper_action(jnp.concatenate([action[:1], end_action])),
                                   env.half_size, env.shape)
        return canvas.draw_segment(canvas_, pen, end, down, env.pen_width)

    def loss(params):
        return sketch(draw(jnp.tanh(params)))

    def error(end_action):
        return jnp.sum((draw(end_action) - target) ** 2)

    optimiser = optax.adam(config.learning_rate)

    def step(carry, _):
        params, opt_state, best, best_error = carry
        updates, opt_state = optimiser.update(jax.grad(loss)(params), opt_state, params)
        params = optax.apply_updates(params, updates)
        moved = jnp.clip(jnp.tanh(params), -1.0, 1.0)
        moved_error = error(moved)
        better = moved_error < best_error
        return (params, opt_state, jnp.where(better, moved, best),
                jnp.where(better, moved_error, best_error)), None

    params = jnp.arctanh(jnp.clip(action[1:], -EDGE, EDGE))
    carry = (params, optimiser.init(params), action[1:], error(action[1:]))
    (_, _, best, _), _ = jax.lax.scan(step, carry, length=config.steps)
    return jnp.where(down > 0, jnp.concatenate([action[:1], best]), action)


def tracking_goal(env: CommanderConfig, pen: jax.Array, end: jax.Array,
                  down: jax.Array) -> jax.Array:
    """The paper goal ``(down, dx, dy)`` in ``[0, 1]^3`` that moves the pen from ``pen`` to
    ``end`` (clipped into the stroke square): the inverse of ``canvas.stroke_end``."""
    offset = (end - pen) / env.half_size
    dx = 0.5 * (1.0 + offset[0])
    dy = 0.5 * (1.0 - offset[1])
    return jnp.clip(jnp.stack([down, dx, dy]), 0.0, 1.0)
