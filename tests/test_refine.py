"""Test-time refinement: the plan replays as the env draws, refinement stays in the action
space and never makes a sketch worse, and the tracking goal inverts the stroke geometry."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl import data
from ddhrl.commander import refine
from ddhrl.commander.config import default_config
from ddhrl.commander.env import CommanderEnv, paper_action
from ddhrl.core import canvas
from ddhrl.core.quality import relative_l2
from ddhrl.stroker import robot
from experiments.baselines import sketch_targets
from experiments.baselines.floor import floor_sketch, play_actions
from experiments.baselines.greedy import greedy_sketch

UR5E = robot.get("ur5e")


CONFIG = dataclasses.replace(default_config(), episode_length=12)
FAST = refine.RefineConfig(steps=40)


@pytest.fixture(scope="module")
def env():
    return CommanderEnv(data.load("builtin:test", size=CONFIG.size, limit=3).images, CONFIG)


def random_plans(key, n):
    return jax.random.uniform(key, (n, CONFIG.episode_length, 3), minval=-1.0, maxval=1.0)


def test_a_plan_draws_as_the_env_steps(env):
    actions = random_plans(jax.random.key(0), 1)[0]
    target = env.targets[0]
    final = play_actions(env, target, actions)
    drawn, ends, downs = refine.draw_plan(CONFIG, env.reset_to(target).pipeline_state.pen,
                                          actions)
    np.testing.assert_allclose(drawn, final.pipeline_state.canvas, atol=1e-6)
    np.testing.assert_allclose(ends[-1], final.pipeline_state.pen, atol=1e-6)
    np.testing.assert_array_equal(downs, (actions[:, 0] > 0).astype(np.float32))


def test_refinement_never_worsens_a_sketch_and_stays_in_the_action_space(env):
    pen = jnp.full((2,), 0.5 * CONFIG.size)
    plans = random_plans(jax.random.key(1), len(env.targets))
    refined = jax.jit(jax.vmap(functools.partial(refine.refine_plan, CONFIG, FAST),
                               in_axes=(0, None, 0)))(env.targets, pen, plans)
    assert float(jnp.max(jnp.abs(refined))) <= 1.0

    def score(plan, target):
        return relative_l2(refine.draw_plan(CONFIG, pen, plan)[0], target)

    before = jax.vmap(score)(plans, env.targets)
    after = jax.vmap(score)(refined, env.targets)
    assert np.all(np.asarray(after) <= np.asarray(before) + 1e-7)
    assert float(jnp.mean(after)) < float(jnp.mean(before)) - 0.1, (before, after)


def test_refinement_pulls_a_stroke_onto_a_target_line():
    shape, pen = CONFIG.shape, jnp.array([10.0, 21.0])
    target = canvas.render_segments(jnp.array([[10.0, 21.0]]), jnp.array([[15.0, 21.0]]),
                                    jnp.ones(1), shape)
    # One pen-down stroke aimed 1.5 px low, then strokes lifted in place.
    first = jnp.array([0.8, 1.0, 0.5 - 1.5 / (2 * CONFIG.half_size)])
    plan = jnp.concatenate([first[None], jnp.tile(jnp.array([[-0.8, 0.0, 0.0]]), (11, 1))])
    refined = refine.refine_plan(CONFIG, FAST, target, pen, plan)
    before = relative_l2(refine.draw_plan(CONFIG, pen, plan)[0], target)
    after = relative_l2(refine.draw_plan(CONFIG, pen, refined)[0], target)
    assert float(after) < 0.3 * float(before), (before, after)


def stroke_error(canvas_, pen, target, action):
    end, down = canvas.stroke_end(pen, paper_action(action), CONFIG.half_size, CONFIG.shape)
    drawn = canvas.draw_segment(canvas_, pen, end, down, CONFIG.pen_width)
    return jnp.sum((drawn - target) ** 2)


def test_stroke_refinement_pulls_a_stroke_onto_a_target_line():
    shape, pen = CONFIG.shape, jnp.array([10.0, 21.0])
    target = canvas.render_segments(jnp.array([[10.0, 21.0]]), jnp.array([[15.0, 21.0]]),
                                    jnp.ones(1), shape)
    aimed_low = jnp.array([0.8, 1.0, 0.5 - 1.5 / (2 * CONFIG.half_size)])
    blank = jnp.zeros(shape)
    moved = refine.refine_stroke(CONFIG, refine.RefineConfig(steps=20, learning_rate=0.1), blank,
                                 pen, target, aimed_low)
    assert float(moved[0]) == float(aimed_low[0])  # the pen-down flag is held
    before = stroke_error(blank, pen, target, aimed_low)
    assert float(stroke_error(blank, pen, target, moved)) < 0.3 * float(before)


def test_stroke_refinement_never_worsens_a_stroke_and_leaves_pen_up_strokes(env):
    keys = jax.random.split(jax.random.key(3), 3)
    n = 24
    targets = env.targets[jnp.arange(n) % len(env.targets)]
    canvases = jax.random.uniform(keys[0], (n, *CONFIG.shape)) * (
        jax.random.uniform(keys[1], (n, *CONFIG.shape)) < 0.1)
    pens = jax.random.uniform(keys[2], (n, 2), minval=2.0, maxval=CONFIG.size - 2.0)
    actions = random_plans(jax.random.key(4), 1)[0].repeat(2, axis=0)
    refined = jax.jit(jax.vmap(functools.partial(refine.refine_stroke, CONFIG, FAST)))(
        canvases, pens, targets, actions)
    assert float(jnp.max(jnp.abs(refined))) <= 1.0
    down = np.asarray(actions[:, 0] > 0)
    np.testing.assert_array_equal(refined[~down], actions[~down])
    np.testing.assert_array_equal(refined[:, 0], actions[:, 0])
    before = jax.vmap(stroke_error)(canvases, pens, targets, actions)
    after = jax.vmap(stroke_error)(canvases, pens, targets, refined)
    assert np.all(np.asarray(after) <= np.asarray(before))
    assert np.sum(np.asarray(after) < np.asarray(before) - 1e-3) >= down.sum() // 2
    np.testing.assert_array_equal(refine.refine_stroke(
        CONFIG, refine.RefineConfig(steps=0), canvases[0], pens[0], targets[0], actions[0]),
        actions[0])


def test_no_steps_returns_the_plan():
    plan = random_plans(jax.random.key(2), 1)[0]
    target = jnp.ones(CONFIG.shape)
    same = refine.refine_plan(CONFIG, refine.RefineConfig(steps=0), target, jnp.zeros(2), plan)
    np.testing.assert_array_equal(same, plan)
    with pytest.raises(ValueError, match="steps must be >= 0"):
        refine.RefineConfig(steps=-1)


def test_the_tracking_goal_reaches_the_planned_end_from_anywhere_in_the_square():
    key = jax.random.key(3)
    pens = jax.random.uniform(key, (64, 2), minval=8.0, maxval=34.0)
    offsets = jax.random.uniform(jax.random.fold_in(key, 1), (64, 2), minval=-1.0, maxval=1.0)
    ends = pens + CONFIG.half_size * offsets
    goals = jax.vmap(lambda p, e: refine.tracking_goal(CONFIG, p, e, jnp.float32(1.0)))(pens, ends)
    reached, down = jax.vmap(lambda p, g: canvas.stroke_end(p, g, CONFIG.half_size,
                                                            CONFIG.shape))(pens, goals)
    np.testing.assert_allclose(reached, ends, atol=1e-4)
    np.testing.assert_array_equal(down, 1.0)
    # A planned end beyond the square is clipped onto it, never past it.
    far = refine.tracking_goal(CONFIG, pens[0], pens[0] + 30.0, jnp.float32(0.0))
    assert float(far.min()) >= 0.0 and float(far.max()) <= 1.0 and float(far[0]) == 0.0
    assert paper_action(jnp.zeros(3)).shape == (3,)


def test_the_floor_is_no_worse_than_its_greedy_start(env):
    # Under the same key the floor's first greedy start is the greedy baseline's sketch.
    key = jax.random.key(4)
    greedy = jax.jit(functools.partial(sketch_targets, functools.partial(
        greedy_sketch, env, num_candidates=16)))(env.targets, key)
    floor = jax.jit(functools.partial(sketch_targets, functools.partial(
        floor_sketch, env, num_candidates=16, config=FAST)))(env.targets, key)
    g, f = np.asarray(greedy.metrics["rel_l2"]), np.asarray(floor.metrics["rel_l2"])
    assert np.all(f <= g + 1e-6) and f.mean() < g.mean(), (g, f)


def test_a_plan_inks_as_the_arm_lands_and_lifts_its_pen():
    """landing / lifting: a pen-down stroke after a pen-up one inks only its end, a pen-up one
    after a pen-down one its start; consecutive pen-down strokes ink whole."""
    pen = jnp.array([5.0, 21.5])  # on the centre of pixel row 21
    step = CONFIG.half_size  # each stroke moves right by the whole half square
    plan = jnp.array([[0.8, 1.0, 0.0], [0.8, 1.0, 0.0], [-0.8, 1.0, 0.0]]
                     + [[-0.8, 0.0, 0.0]] * (CONFIG.episode_length - 3))
    drawn, ends, _ = refine.draw_plan(CONFIG, pen, plan, landing=0.6, lifting=0.3)
    np.testing.assert_allclose(ends[2], [5.0 + 3 * step, 21.5])
    row = np.asarray(drawn[21])  # pixel i's centre is at x = i + 0.5
    x = np.arange(CONFIG.size) + 0.5
    landed, lifted = 5.0 + 0.6 * step, 5.0 + 2 * step + 0.3 * step
    assert row[x < landed - 1.5].max() < 0.05  # the first stroke in the air
    assert row[(x > landed + 0.5) & (x < lifted - 0.5)].min() > 0.5  # down, then down again
    assert row[x > lifted + 1.5].max() < 0.05  # the pen-up stroke, once lifted
    whole = np.asarray(refine.draw_plan(CONFIG, pen, plan)[0][21])
    assert whole[(x > 5.5) & (x < 5.0 + 2 * step - 0.5)].min() > 0.5
    assert whole[x > 5.0 + 2 * step + 1.5].max() < 0.05
    with pytest.raises(ValueError, match="landing and lifting"):
        refine.RefineConfig(landing=1.0)


def test_ink_timing_reads_where_the_tip_lands_and_lifts_off_the_paper():
    from ddhrl.deploy import rollout
    from ddhrl.stroker.config import StrokerConfig

    cfg, substeps = StrokerConfig(), 10
    downs = np.array([0.0, 1.0, 1.0, 0.0, 1.0])  # up; down after up; down; up after down; down
    starts = np.array([[5.0, 21.5], [10.0, 21.5], [15.0, 21.5], [15.0, 26.5], [20.0, 26.5]])
    ends = np.array([[10.0, 21.5], [15.0, 21.5], [15.0, 26.5], [20.0, 26.5], [20.0, 31.5]])
    share = (np.arange(substeps) + 1) / substeps  # the tip's way along its stroke, per substep
    px = starts[:, None] + share[None, :, None] * (ends - starts)[:, None]
    touching = np.stack([np.zeros(substeps), share >= 0.7, np.ones(substeps), share <= 0.2,
                         share >= 0.7])
    xy = np.asarray(UR5E.canvas_to_world(jnp.asarray(px), cfg.canvas_px, cfg.metres_per_px))
    tips = np.concatenate([xy, np.zeros((*xy.shape[:-1], 1))], -1)
    empty = {name: None for name in rollout.Sketches._fields}
    sketches = rollout.Sketches(**{**empty, "tip_trace": tips[None], "tip_contact": touching[None],
                                   "pen_down": downs[None], "executed": np.ones((1, 5))})
    assert rollout.ink_timing(sketches, cfg) == pytest.approx((0.7, 0.2))
    # A stroke that did not execute (a protective stop) does not count.
    stopped = sketches._replace(executed=np.array([[1.0, 1.0, 1.0, 0.0, 0.0]]))
    assert rollout.ink_timing(stopped, cfg) == pytest.approx((0.7, 0.0))
