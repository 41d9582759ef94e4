"""SN-GAN discriminator: spectral norm ~1, it learns real vs fake, Eq. 1 telescopes, Polyak flag."""

import dataclasses
import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.commander import discriminator as D
from ddhrl.commander.encoders import canvas_and_target
from ddhrl.commander.env import CommanderEnv
from ddhrl.core import canvas
from ddhrl.core.quality import gaussian_blur

SIZE = 42
TINY = D.DiscriminatorConfig(channels=(8, 16), learning_rate=1e-3)


def drawings(key, n: int, strokes: int = 3) -> jax.Array:
    """``n`` canvases of ``strokes`` random segments."""
    k0, k1 = jax.random.split(key)
    p0 = jax.random.uniform(k0, (n, strokes, 2), minval=6, maxval=SIZE - 6)
    p1 = jax.random.uniform(k1, (n, strokes, 2), minval=6, maxval=SIZE - 6)
    render = jax.vmap(lambda a, b: canvas.render_segments(a, b, jnp.ones(strokes), (SIZE, SIZE)))
    return render(p0, p1)


def top_singular_value(matrix) -> float:
    return float(np.linalg.svd(np.asarray(matrix, np.float64), compute_uv=False)[0])


def converge(module, x, iterations: int = 30):
    """Variables of ``module`` after ``iterations`` power-iteration updates (weights fixed)."""
    variables = module.init(jax.random.key(0), x, update_stats=False)
    # Scale the kernel far from norm 1 so a pass cannot come from the initialiser.
    params = jax.tree.map(lambda w: 7.0 * w, variables["params"])
    spectral = variables[D.SPECTRAL]
    for _ in range(iterations):
        _, new = module.apply({"params": params, D.SPECTRAL: spectral}, x, update_stats=True,
                              mutable=[D.SPECTRAL])
        spectral = new[D.SPECTRAL]
    return {"params": params, D.SPECTRAL: spectral}


def jacobian_top_singular_value(module, variables, x) -> float:
    def f(flat):
        return module.apply(variables, flat.reshape(x.shape), update_stats=False).ravel()

    return top_singular_value(jax.jacobian(f)(x.ravel()))


@pytest.mark.parametrize(
    "layer, x",
    [
        (nn.Dense(16), jnp.ones((1, 24))),
        # A kernel-sized VALID conv maps one patch to one pixel: its Jacobian is the
        # (kh*kw*cin, cout) matrix that SN-GAN normalises.
        (nn.Conv(8, (4, 4), padding="VALID"), jnp.ones((1, 4, 4, 3))),
    ],
    ids=["dense", "conv"],
)
def test_spectral_norm_largest_singular_value_is_one(layer, x):
    module = nn.SpectralNorm(layer, collection_name=D.SPECTRAL)
    variables = converge(module, x)
    kernel = variables["params"]["layer_instance"]["kernel"]
    assert top_singular_value(kernel.reshape(-1, kernel.shape[-1])) > 2.0
    assert jacobian_top_singular_value(module, variables, x) == pytest.approx(1.0, abs=1e-3)


def normalised_top_singular_values(params, spectral) -> dict[str, float]:
    """Largest singular value of each layer's kernel matrix divided by its stored sigma."""
    # Stats are keyed "<layer>/kernel/sigma"; every layer of the network must have them.
    sigmas = {k.split("/")[0]: v for stats in spectral.values() for k, v in stats.items()
              if k.endswith("/sigma")}
    assert set(sigmas) == set(params) == {"Conv_0", "Conv_1", "Dense_0"}
    return {
        layer: top_singular_value(
            params[layer]["kernel"].reshape(-1, params[layer]["kernel"].shape[-1]) / sigma
        )
        for layer, sigma in sigmas.items()
    }


def test_discriminator_layers_are_normalised_at_init_and_while_training():
    config = dataclasses.replace(TINY, tau=0.5)
    state = D.init(config, jax.random.key(0), (SIZE, SIZE))
    for values in (normalised_top_singular_values(state.params, state.spectral),
                   normalised_top_singular_values(state.avg_params, state.avg_spectral)):
        assert values == pytest.approx(dict.fromkeys(values, 1.0), abs=1e-3)
    targets = drawings(jax.random.key(1), 4)
    update = jax.jit(lambda s: D.update(config, s, jnp.zeros_like(targets), targets)[0])
    for _ in range(100):
        state = update(state)
    # One power iteration per update tracks the moving weights to within a few percent.
    for values in (normalised_top_singular_values(state.params, state.spectral),
                   normalised_top_singular_values(state.avg_params, state.avg_spectral)):
        assert values == pytest.approx(dict.fromkeys(values, 1.0), abs=2e-2)


@pytest.mark.slow
def test_discriminator_separates_real_from_fake():
    """A few hundred tiny updates, scanned inside jit as a SAC step would run them."""
    config = TINY
    state = D.init(config, jax.random.key(0), (SIZE, SIZE))
    batch, updates = 16, 300

    def one_update(state, key):
        kt, kf = jax.random.split(key)
        targets = drawings(kt, batch)
        fakes = drawings(kf, batch)  # wrong drawings of the same target
        return D.update(config, state, fakes, targets)

    train = jax.jit(
        lambda s: jax.lax.scan(one_update, s, jax.random.split(jax.random.key(1), updates)))
    # At full optimisation: the suite's lowest level (conftest) runs these convolutions a
    # dozen times slower, and this is the one test that runs many of them.
    state, metrics = train.lower(state).compile({"xla_backend_optimization_level": 2})(state)
    loss = np.asarray(metrics["discriminator/loss"])
    assert loss[-20:].mean() < 0.5 * loss[:20].mean()
    held_targets = drawings(jax.random.key(2), 32)
    held_fakes = drawings(jax.random.key(3), 32)
    online = dataclasses.replace(config, reward_params="online")
    real = D.score(online, state, held_targets, held_targets)
    fake = D.score(online, state, held_fakes, held_targets)
    assert float(jnp.mean(real > fake)) >= 0.9


def test_reward_telescopes_over_an_episode():
    env = CommanderEnv(np.asarray(drawings(jax.random.key(0), 3)))
    state = D.init(TINY, jax.random.key(1), (SIZE, SIZE))

    def body(env_state, action):
        nxt = env.step(env_state, action)
        return nxt, (env_state.obs, nxt.obs)

    actions = jax.random.uniform(jax.random.key(2), (50, 3), minval=-1, maxval=1)
    first = env.reset_to(env.targets[0])
    final, (obs, next_obs) = jax.lax.scan(body, first, actions)
    rewards = D.reward_from_obs(TINY, state, obs, next_obs)
    assert rewards.shape == (50,)
    v_final, i = canvas_and_target(final.obs[None])
    v_0, _ = canvas_and_target(first.obs[None])
    expected = D.score(TINY, state, v_final, i) - D.score(TINY, state, v_0, i)
    assert float(rewards.sum()) == pytest.approx(float(expected[0]), abs=1e-4)
    assert float(jnp.abs(rewards).max()) > 0.0


def test_update_from_obs_uses_next_canvases_as_fakes():
    env = CommanderEnv(np.asarray(drawings(jax.random.key(0), 4)))
    state = D.init(TINY, jax.random.key(1), (SIZE, SIZE))
    keys = jax.random.split(jax.random.key(2), 4)
    actions = jax.random.uniform(jax.random.key(3), (4, 3), minval=-1, maxval=1)
    next_obs = jax.vmap(lambda k, a: env.step(env.reset(k), a))(keys, actions).obs
    by_obs, m_obs = jax.jit(lambda s, o: D.update_from_obs(TINY, s, o))(state, next_obs)
    canvases, targets = canvas_and_target(next_obs)
    by_canvas, m_canvas = jax.jit(lambda s, c, t: D.update(TINY, s, c, t))(
        state, canvases, targets
    )
    for a, b in zip(jax.tree.leaves((by_obs, m_obs)), jax.tree.leaves((by_canvas, m_canvas)),
                    strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_data_parallel_update_equals_full_batch_update():
    """Two 'devices' (vmap with an axis name) with half a batch each = one full-batch update."""
    state = D.init(TINY, jax.random.key(0), (SIZE, SIZE))
    targets, fakes = drawings(jax.random.key(1), 8), drawings(jax.random.key(2), 8)
    full, full_metrics = jax.jit(lambda s: D.update(TINY, s, fakes, targets))(state)
    halves = jax.jit(jax.vmap(
        lambda f, t: D.update(TINY, state, f, t, axis_name="devices"), axis_name="devices"
    ))(fakes.reshape(2, 4, SIZE, SIZE), targets.reshape(2, 4, SIZE, SIZE))
    # Adam's first moment is (1 - b1) * gradient: equal moments = equal averaged gradients.
    # (Params are not compared: Adam's first step moves by ~lr * sign(g), which turns
    # summation-order noise in a near-zero gradient into an lr-sized difference.)
    (half_states, half_metrics) = halves
    for a, b in zip(jax.tree.leaves((full.opt_state, full.spectral, full_metrics)),
                    jax.tree.leaves((half_states.opt_state, half_states.spectral, half_metrics)),
                    strict=True):
        np.testing.assert_allclose(b, np.broadcast_to(a, b.shape), rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("tau", [0.0, 1.0])
def test_polyak_flag_selects_reward_network(tau):
    polyak = dataclasses.replace(TINY, tau=tau, reward_params="polyak")
    online = dataclasses.replace(polyak, reward_params="online")
    state = D.init(polyak, jax.random.key(0), (SIZE, SIZE))
    targets, fakes = drawings(jax.random.key(1), 8), drawings(jax.random.key(2), 8)
    before = D.reward(online, state, jnp.zeros_like(fakes), fakes, targets)
    update = jax.jit(lambda s: D.update(polyak, s, fakes, targets)[0])
    for _ in range(3):
        state = update(state)
    after_online = D.reward(online, state, jnp.zeros_like(fakes), fakes, targets)
    after_polyak = D.reward(polyak, state, jnp.zeros_like(fakes), fakes, targets)
    assert float(jnp.abs(after_online - before).max()) > 1e-3  # the online net moved
    reference = before if tau == 0.0 else after_online
    np.testing.assert_allclose(after_polyak, reference, atol=1e-5)


def test_wgan_loss_trains():
    config = dataclasses.replace(TINY, loss="wgan")
    state = D.init(config, jax.random.key(0), (SIZE, SIZE))
    targets, fakes = drawings(jax.random.key(1), 8), drawings(jax.random.key(2), 8)
    update = jax.jit(lambda s: D.update(config, s, fakes, targets))
    state, first = update(state)
    for _ in range(30):
        state, metrics = update(state)
    gap = metrics["discriminator/real_score"] - metrics["discriminator/fake_score"]
    first_gap = first["discriminator/real_score"] - first["discriminator/fake_score"]
    assert float(gap) > float(first_gap) + 0.1


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="loss"):
        D.DiscriminatorConfig(loss="bce")
    with pytest.raises(ValueError, match="gp_weight"):
        D.DiscriminatorConfig(loss="wgan-gp", gp_weight=-1.0)
    with pytest.raises(ValueError, match="reward_params"):
        D.DiscriminatorConfig(reward_params="target")
    with pytest.raises(ValueError, match="input_blur"):
        D.DiscriminatorConfig(input_blur=-1.0)


def test_input_blur_scores_the_blurred_pair():
    """With ``input_blur`` d scores (V, I) as the same weights score the blurred planes."""
    targets = drawings(jax.random.key(1), 4)
    shifted = jnp.roll(targets, 1, axis=-1)
    blurred = dataclasses.replace(TINY, input_blur=1.0)
    state = D.init(blurred, jax.random.key(0), (SIZE, SIZE))
    sharp_net, blur_net = D._network(TINY), D._network(blurred)
    variables = {"params": state.params, D.SPECTRAL: state.spectral}
    score = lambda net, v, i: net.apply(variables, v, i, update_stats=False)  # noqa: E731
    np.testing.assert_allclose(
        score(blur_net, shifted, targets),
        score(sharp_net, gaussian_blur(shifted, 1.0), gaussian_blur(targets, 1.0)), rtol=1e-5,
        atol=1e-6)
    assert not np.allclose(score(blur_net, shifted, targets), score(sharp_net, shifted, targets))


def test_the_gradient_penalty_pulls_the_slope_between_fake_and_real_to_one():
    targets, fakes = drawings(jax.random.key(1), 8), drawings(jax.random.key(2), 8)
    start, penalties = D.init(TINY, jax.random.key(0), (SIZE, SIZE)), {}
    for loss in ("wgan", "wgan-gp"):
        config, state = dataclasses.replace(TINY, loss=loss), start
        update = jax.jit(lambda s, config=config: D.update(config, s, fakes, targets))
        for _ in range(60):
            state, _ = update(state)
        variables = {"params": state.params, D.SPECTRAL: state.spectral}
        penalties[loss] = float(D._gradient_penalty(D._network(config), variables, fakes,
                                                    targets))
    assert penalties["wgan-gp"] < 0.5 * penalties["wgan"]


def test_a_zero_penalty_weight_is_the_wgan_update():
    targets, fakes = drawings(jax.random.key(1), 4), drawings(jax.random.key(2), 4)
    state = D.init(TINY, jax.random.key(0), (SIZE, SIZE))  # the loss does not enter init
    states = [jax.jit(functools.partial(D.update, config))(state, fakes, targets)[0].params
              for config in (dataclasses.replace(TINY, loss="wgan"),
                             dataclasses.replace(TINY, loss="wgan-gp", gp_weight=0.0))]
    for a, b in zip(jax.tree.leaves(states[0]), jax.tree.leaves(states[1]), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
