"""CommanderEnv: shapes, stroke geometry, pen-up moves, truncation, vmap, reward, bad input."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.commander.config import CANVAS, PEN, TARGET, CommanderConfig
from ddhrl.commander.encoders import LearnedSurround, canvas_and_target, egocentric_features
from ddhrl.commander.env import CommanderEnv
from ddhrl.core import canvas
from ddhrl.core.geometry import Geometry
from ddhrl.core.quality import relative_l2

SIZE = 42


def line_targets(n: int, seed: int = 0) -> np.ndarray:
    """``n`` targets of three random pen-down segments each."""
    rng = np.random.default_rng(seed)
    p0 = rng.uniform(6, SIZE - 6, (n, 3, 2)).astype(np.float32)
    p1 = rng.uniform(6, SIZE - 6, (n, 3, 2)).astype(np.float32)
    render = jax.vmap(lambda a, b: canvas.render_segments(a, b, jnp.ones(3), (SIZE, SIZE)))
    return np.asarray(render(p0, p1))


@pytest.fixture(scope="module")
def env():
    return CommanderEnv(line_targets(4))


def test_shapes_and_dtypes(env):
    state = env.reset(jax.random.key(0))
    assert state.obs.shape == env.observation_shape == (SIZE, SIZE, 3)
    assert env.observation_size == SIZE * SIZE * 3 and env.action_size == 3
    assert state.obs.dtype == jnp.float32
    nxt = env.step(state, jnp.zeros(3))
    for x in (nxt.reward, nxt.done, nxt.info["truncation"], *nxt.metrics.values()):
        assert x.shape == () and x.dtype == jnp.float32
    assert jax.tree.structure(nxt) == jax.tree.structure(state)
    assert float(state.metrics["rel_l2"]) == pytest.approx(1.0)
    np.testing.assert_array_equal(state.obs[..., TARGET], state.pipeline_state.target)
    np.testing.assert_array_equal(state.obs[..., CANVAS], 0.0)


def test_optional_channels():
    cfg = CommanderConfig(coord_channels=True, step_channel=True)
    env = CommanderEnv(line_targets(2), cfg)
    state = env.step(env.reset(jax.random.key(0)), jnp.zeros(3))
    assert state.obs.shape == env.observation_shape == (SIZE, SIZE, 6)
    x, y, t = state.obs[..., 3], state.obs[..., 4], state.obs[..., 5]
    assert float(x[0, -1]) > float(x[0, 0]) and float(y[-1, 0]) > float(y[0, 0])
    np.testing.assert_allclose(t, 1.0 / cfg.episode_length)


def test_jitted_step_does_not_retrace(env):
    traces = []

    def step(state, action):
        traces.append(1)
        return env.step(state, action)

    step = jax.jit(step)
    state = env.reset(jax.random.key(0))
    for i in range(4):
        state = step(state, jnp.full(3, 0.1 * i))
    assert len(traces) == 1


def test_stroke_draws_between_known_pixels(env):
    # Policy action (1, 1, 0) = paper (down, dx, dy) = (1, 1, 0.5): 5 px to the right.
    state = env.step(env.reset_to(env.targets[0]), jnp.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(state.pipeline_state.pen, [26.0, 21.0])
    ink = np.asarray(state.obs[..., CANVAS])
    assert np.all(ink[20:22, 21:26] > 0.5)  # rows straddling y = 21, columns 21..25
    outside = ink.copy()
    outside[19:23, 19:28] = 0.0
    assert outside.max() == 0.0
    # dy = 1 (policy 1) moves UP, to smaller image y.
    state = env.step(env.reset_to(env.targets[0]), jnp.array([1.0, 0.0, 1.0]))
    np.testing.assert_allclose(state.pipeline_state.pen, [21.0, 16.0])
    ink = np.asarray(state.obs[..., CANVAS])
    assert np.all(ink[16:21, 20:22] > 0.5) and ink[23:].max() == 0.0


def test_pen_up_moves_without_ink(env):
    start = env.reset_to(env.targets[0])
    state = env.step(start, jnp.array([-1.0, 1.0, 1.0]))
    np.testing.assert_allclose(state.pipeline_state.pen, [26.0, 16.0])
    assert float(state.obs[..., CANVAS].max()) == 0.0
    assert float(state.reward) == 0.0 and float(state.metrics["pen_down"]) == 0.0
    pen = np.asarray(state.obs[..., PEN])
    assert np.unravel_index(pen.argmax(), pen.shape) in {(15, 25), (15, 26), (16, 25), (16, 26)}


def test_pen_is_clipped_to_canvas(env):
    state = env.reset_to(env.targets[0])
    for _ in range(6):
        state = env.step(state, jnp.array([-1.0, -1.0, 1.0]))  # up-left, pen up
    np.testing.assert_allclose(state.pipeline_state.pen, [0.0, 0.0])


def test_truncation_after_episode_length(env):
    def body(state, action):
        state = env.step(state, action)
        return state, (state.done, state.info["truncation"])

    actions = jax.random.uniform(jax.random.key(1), (50, 3), minval=-1, maxval=1)
    _, (done, trunc) = jax.jit(lambda s: jax.lax.scan(body, s, actions))(
        env.reset(jax.random.key(0))
    )
    expected = np.zeros(50)
    expected[-1] = 1.0
    np.testing.assert_array_equal(done, expected)
    np.testing.assert_array_equal(trunc, expected)


def test_non_finite_action_terminates(env):
    state = env.step(env.reset_to(env.targets[0]), jnp.array([1.0, jnp.nan, 0.0]))
    assert float(state.done) == 1.0 and float(state.info["truncation"]) == 0.0


def test_vmap_matches_single_envs(env):
    keys = jax.random.split(jax.random.key(3), 8)
    actions = jax.random.uniform(jax.random.key(4), (8, 3), minval=-1, maxval=1)
    batched = jax.jit(jax.vmap(lambda k, a: env.step(env.reset(k), a)))(keys, actions)
    assert batched.obs.shape == (8, SIZE, SIZE, 3)
    for i in (0, 5):
        single = env.step(env.reset(keys[i]), actions[i])
        np.testing.assert_allclose(batched.obs[i], single.obs, atol=1e-6)
        np.testing.assert_allclose(batched.reward[i], single.reward, atol=1e-6)
    # Resets sample targets: 8 envs over 4 targets are not all on the same one.
    _, targets = canvas_and_target(batched.obs)
    assert len({np.asarray(t).tobytes() for t in targets}) > 1


def test_l2_reward_telescopes_to_final_rel_l2(env):
    def body(state, action):
        state = env.step(state, action)
        return state, state.reward

    actions = jax.random.uniform(jax.random.key(5), (50, 3), minval=-1, maxval=1)
    final, rewards = jax.lax.scan(body, env.reset_to(env.targets[1]), actions)
    canvas_, target = canvas_and_target(final.obs)
    assert float(rewards.sum()) == pytest.approx(1.0 - float(relative_l2(canvas_, target)),
                                                 abs=1e-5)
    assert float(final.metrics["rel_l2"]) == pytest.approx(float(relative_l2(canvas_, target)))


@pytest.mark.parametrize(
    "targets, message",
    [
        (np.zeros((2, 40, 42)), "shape"),
        (np.full((2, 42, 42), 2.0), r"\[0, 1\]"),
        (np.zeros((2, 42, 42)), "blank"),
    ],
)
def test_bad_targets_are_rejected(targets, message):
    with pytest.raises(ValueError, match=message):
        CommanderEnv(targets)


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="half_size_px"):
        Geometry(half_size_px=0.0)
    with pytest.raises(ValueError, match="drawing area"):
        Geometry(canvas_px=21)
    # One geometry for every env: a Commander of another canvas cannot be built.
    with pytest.raises(ValueError, match="not this build's"):
        CommanderConfig(geometry=Geometry(canvas_px=21, metres_per_px=0.01))
    with pytest.raises(ValueError, match="pen_sigma"):
        CommanderConfig(pen_sigma=0.0)


def _obs_at(env_, target, pen):
    state = env_.reset_to(target)
    sketch = state.pipeline_state.replace(pen=jnp.asarray(pen, jnp.float32))
    return env_.observe(sketch)


def test_egocentric_features_follow_the_pen():
    """Shifting target and pen together by whole pixels leaves the pen-centred ink views equal
    (only the canvas border moves); the fovea's centre is the pen's pixel; pixels past the
    border read as outside."""
    size, r = 42, 7
    target = np.zeros((1, size, size), np.float32)
    target[0, 12:20, 15] = 1.0  # a vertical bar
    shifted = np.roll(target, (6, 9), axis=(1, 2))
    env_ = CommanderEnv(target)
    a = egocentric_features(_obs_at(env_, target[0], (15.3, 16.2)), r)
    b = egocentric_features(_obs_at(env_, shifted[0], (24.3, 22.2)), r)
    n_fovea = (2 * r + 1) ** 2 * 4
    np.testing.assert_allclose(a[:n_fovea], b[:n_fovea], atol=1e-6)
    ink_a, ink_b = (np.asarray(f[n_fovea:]).reshape(-1, 3)[:, :2] for f in (a, b))
    np.testing.assert_allclose(ink_a, ink_b, atol=1e-6)
    assert ink_a.max() > 0.0
    inside_a, inside_b = (np.asarray(f[n_fovea:]).reshape(-1, 3)[:, 2] for f in (a, b))
    assert not np.allclose(inside_a, inside_b)
    fovea = np.asarray(a[:n_fovea]).reshape(2 * r + 1, 2 * r + 1, 4)
    assert np.unravel_index(np.argmax(fovea[..., 2]), fovea.shape[:2]) == (r, r)  # pen plane
    assert fovea[r, r, 1] == 1.0 and fovea[r - 4, r, 1] == 1.0  # the bar runs through the pen
    corner = egocentric_features(_obs_at(env_, target[0], (0.2, 0.2)), r)
    fovea = np.asarray(corner[:n_fovea]).reshape(2 * r + 1, 2 * r + 1, 4)
    assert fovea[r, r, 3] == 1.0 and fovea[r - 1, r, 3] == 0.0 and fovea[r, r - 1, 3] == 0.0
    assert not np.allclose(corner, a)


def test_raw_ego_surround_pools_canvas_and_target_instead_of_their_difference():
    """``ego_surround="raw"``: the same fovea, and the surround's first two planes are the
    pooled canvas and target, whose difference is the hand-made planes' (missing - excess)."""
    target = np.zeros((1, 42, 42), np.float32)
    target[0, 12:20, 15] = 1.0
    env_ = CommanderEnv(target, CommanderConfig(ego_surround="raw"))
    state = env_.reset_to(target[0])
    state = env_.step(state, jnp.array([1.0, 0.6, 0.8]))  # a stroke that misses the bar
    obs = env_.observe(state.pipeline_state)
    raw, made = env_.features(obs), CommanderEnv(target).features(obs)
    n_fovea = 15 * 15 * 4
    np.testing.assert_array_equal(raw[:n_fovea], made[:n_fovea])
    raw_s, made_s = (np.asarray(f[n_fovea:]).reshape(-1, 3) for f in (raw, made))
    np.testing.assert_allclose(raw_s[:, 1] - raw_s[:, 0], made_s[:, 0] - made_s[:, 1], atol=1e-6)
    assert raw_s[:, 0].max() > 0 and made_s[:, 1].max() > 0  # the canvas has ink off the target
    assert not np.allclose(raw_s[:, :2], made_s[:, :2])
    with pytest.raises(ValueError, match="ego_surround"):
        CommanderConfig(ego_surround="diff")


@pytest.mark.parametrize("surround, by_hand_kernel", [
    ("learned", [[-1.0, 1.0], [1.0, -1.0]]),  # rows: canvas, target; columns: the maps
    ("learned_signed", [[-1.0], [1.0]]),  # one map I - V and its opposite
])
def test_learned_ego_surround_holds_the_hand_made_maps_as_one_setting_of_its_weights(
        surround, by_hand_kernel):
    """A learned surround: a module on a batch whose pointwise maps, set to ``relu(I - V)``
    and ``relu(V - I)``, give the hand-made features exactly, and whose own initial maps differ
    from them; networks built twice compare equal."""
    target = np.zeros((1, 42, 42), np.float32)
    target[0, 12:20, 15] = 1.0
    config = CommanderConfig(ego_surround=surround)
    env_ = CommanderEnv(target, config)
    assert env_.features == CommanderEnv(target, config).features
    assert isinstance(env_.features, LearnedSurround)
    state = env_.step(env_.reset_to(target[0]), jnp.array([1.0, 0.6, 0.8]))
    obs = env_.observe(state.pipeline_state)[None]
    module = dataclasses.replace(env_.features, maps=2)
    params = module.init(jax.random.key(0), obs)
    made = jax.vmap(CommanderEnv(target).features)(obs)
    assert module.apply(params, obs).shape == made.shape
    assert not np.allclose(module.apply(params, obs), made)
    kernel = jnp.array(by_hand_kernel)
    by_hand = {"params": {"pointwise": {"kernel": kernel, "bias": jnp.zeros(kernel.shape[1])}}}
    np.testing.assert_allclose(module.apply(by_hand, obs), made, atol=1e-6)
    assert made[0, 15 * 15 * 4:].max() > 0


def test_a_signed_learned_surround_has_no_dead_map():
    """Each signed pair ``relu(z), relu(-z)`` has one map that is nonzero wherever ``z`` is,
    whatever the weights' signs; plain relu maps with negative weights are zero everywhere."""
    obs = jnp.asarray(np.random.default_rng(0).uniform(size=(2, 42, 42, 3)), jnp.float32)
    negative = {"params": {"pointwise": {"kernel": -jnp.ones((2, 2)), "bias": jnp.zeros(2)}}}
    plain = LearnedSurround(maps=2).apply(negative, obs)
    signed = LearnedSurround(maps=4, signed=True).apply(negative, obs)
    surround = slice(15 * 15 * 4, None)
    cells = plain[:, surround].reshape(2, -1, 3)
    assert np.all(cells[..., :2] == 0) and cells[..., 2].max() > 0
    assert signed[:, surround].reshape(2, -1, 5)[..., 2:4].max() > 0
    with pytest.raises(ValueError, match="even number"):
        LearnedSurround(maps=3, signed=True).init(jax.random.key(0), obs)


def test_ink_start_puts_the_pen_on_target_ink():
    targets = line_targets(4, seed=3)
    env_ = CommanderEnv(targets, CommanderConfig(pen_start="ink"))
    states = jax.jit(jax.vmap(env_.reset))(jax.random.split(jax.random.key(0), 64))
    pens = np.asarray(states.pipeline_state.pen)
    cols, rows = np.floor(pens).astype(int).T
    ink = np.asarray(states.pipeline_state.target)[np.arange(64), rows, cols]
    assert np.all(ink >= 0.5)
    assert len({tuple(p) for p in pens}) > 16  # spread over the strokes, not one pixel
    centre = env_.reset_to(targets[0]).pipeline_state.pen
    np.testing.assert_array_equal(centre, [21.0, 21.0])
    with pytest.raises(ValueError, match="pen_start"):
        CommanderConfig(pen_start="corner")


def test_the_blurred_reward_term_pays_a_near_miss_by_how_near_it_came():
    from ddhrl.commander.env import stroke_reward

    blank = jnp.zeros((42, 42), jnp.float32)
    pen_width = CommanderConfig().pen_width

    def line(y):
        return canvas.draw_segment(blank, jnp.array([12.0, y]), jnp.array([30.0, y]), 1.0,
                                   pen_width)

    target = line(20.0)
    plain, blurred = CommanderConfig(), CommanderConfig(reward_blur_weight=1.0)

    def rewards(config):
        return [float(stroke_reward(blank, line(y), target, config)) for y in (20.0, 21.5, 26.0)]

    for config in (plain, blurred):
        exact, near, far = rewards(config)
        assert exact > near > far
    # Share of the exact stroke's reward (over the far one's) that a stroke 1.5 px off earns.
    (e0, n0, f0), (e1, n1, f1) = rewards(plain), rewards(blurred)
    assert (n1 - f1) / (e1 - f1) > (n0 - f0) / (e0 - f0) + 0.1
    # With weight 0 it is the env's plain L2 reward.
    assert rewards(plain)[0] == pytest.approx(float(relative_l2(blank, target)
                                                    - relative_l2(target, target)))


def test_the_blurred_reward_term_is_refused_where_it_cannot_apply():
    from ddhrl.commander.config import PRESETS

    with pytest.raises(ValueError, match="reward_blur_weight must be finite and >= 0"):
        CommanderConfig(reward_blur_weight=-1.0)
    blur = CommanderConfig(reward_blur_weight=1.0)
    ego = PRESETS["ego"]
    with pytest.raises(ValueError, match="needs reward='l2'"):
        dataclasses.replace(ego, reward="discriminator", env=blur)
    assert dataclasses.replace(ego, env=blur).env.reward_blur_weight == 1.0
