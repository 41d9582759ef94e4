"""n-step returns from the replay ring: each sampled transition is its episode's next n steps,
cut at the episode's end, at a termination and at the newest row, with the discount the loss's
bootstrap needs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.commander.config import REWARDS, CommanderTrainConfig
from ddhrl.sac import buffer as buffer_lib
from ddhrl.sac import nstep
from ddhrl.sac.losses import Transition

GAMMA = 0.9
COLUMNS, ROWS, STEPS = 3, 11, 29  # 29 steps into 11 rows: the ring wraps


def history():
    """Per column, each env step: its episode id, reward, discount and next observation.
    Column 0's episodes last 4 steps; column 1's 5, some ending early in a termination that
    keeps the episode's id (so only the discount can stop the window there); column 2's one
    episode outlasts the ring (so only the ring's newest row can stop it)."""
    steps = []
    for t in range(STEPS):
        row = []
        for c, length in enumerate((4, 5, 10 * STEPS)):
            episode, within = divmod(t, length)
            terminated = c == 1 and within == 2 and episode % 2 == 1
            row.append({"episode": 100 * c + episode, "reward": float(1 + t + 10 * c),
                        "discount": 0.0 if terminated else 1.0, "next_obs": float(1000 + t)})
        steps.append(row)
    return steps


def ring(steps):
    example = Transition(obs=jnp.zeros(()), action=jnp.zeros(1), reward=jnp.zeros(()),
                         discount=jnp.zeros(()), next_obs=jnp.zeros(()),
                         extras={"episode": jnp.zeros((), jnp.int32)})
    buffer = buffer_lib.init(example, ROWS, COLUMNS)
    for t, row in enumerate(steps):
        buffer = buffer_lib.insert(buffer, Transition(
            obs=jnp.full(COLUMNS, float(t)), action=jnp.zeros((COLUMNS, 1)),
            reward=jnp.array([s["reward"] for s in row]),
            discount=jnp.array([s["discount"] for s in row]),
            next_obs=jnp.array([s["next_obs"] for s in row]),
            extras={"episode": jnp.array([s["episode"] for s in row], jnp.int32)}))
    return buffer


def expected(steps, t, c, n):
    """The n-step transition from step t of column c, computed from the history."""
    reward, power, discount, next_obs = 0.0, 1.0, 1.0, None
    for k in range(n):
        if t + k >= STEPS or steps[t + k][c]["episode"] != steps[t][c]["episode"]:
            break
        step = steps[t + k][c]
        reward += GAMMA ** k * step["reward"]
        power, discount, next_obs = GAMMA ** k, step["discount"], step["next_obs"]
        if step["discount"] == 0.0:
            break
    return reward, power * discount, next_obs


@pytest.mark.parametrize("n", [1, 3, 5])
def test_each_sampled_transition_is_its_episodes_next_n_steps(n):
    steps = history()
    buffer = ring(steps)
    batch = jax.jit(lambda b, k: nstep.sample(b, k, (400,), n, GAMMA))(
        buffer, jax.random.PRNGKey(n))
    ends = {"episode": 0, "termination": 0, "newest": 0}
    for i in range(400):
        t = int(batch.obs[i])
        c = next(col for col in range(COLUMNS)
                 if steps[t][col]["episode"] == int(batch.extras["episode"][i]))
        reward, discount, next_obs = expected(steps, t, c, n)
        np.testing.assert_allclose(float(batch.reward[i]), reward, rtol=1e-6)
        np.testing.assert_allclose(float(batch.discount[i]), discount, rtol=1e-6)
        assert float(batch.next_obs[i]) == next_obs
        window = steps[t:t + n]
        if len(window) < n:
            ends["newest"] += 1
        elif any(s[c]["discount"] == 0.0 for s in window[:-1]):
            ends["termination"] += 1
        elif any(s[c]["episode"] != window[0][c]["episode"] for s in window):
            ends["episode"] += 1
    if n > 1:  # every way a window ends early was sampled
        assert all(count > 0 for count in ends.values()), ends


def test_one_step_is_the_uniform_sample():
    buffer = ring(history())
    key = jax.random.PRNGKey(3)
    one = nstep.sample(buffer, key, (64,), 1, GAMMA)
    uniform = buffer_lib.sample(buffer, key, (64,))
    for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(uniform), strict=True):
        np.testing.assert_array_equal(a, b)


def test_n_step_refuses_rewards_it_would_miscount():
    with pytest.raises(ValueError, match="n_step must be >= 1"):
        CommanderTrainConfig(n_step=0)
    with pytest.raises(ValueError, match="hindsight"):
        CommanderTrainConfig(n_step=3, hindsight=0.5)
    with pytest.raises(ValueError, match="reward 'l2'"):
        CommanderTrainConfig(n_step=3, reward=next(r for r in REWARDS if r != "l2"))
