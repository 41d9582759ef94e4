"""What the Commander's networks see beyond the raw planes: pen-centred features and a head.

``egocentric_features`` (SAC's "ego" encoder) re-centres the canvas and target on the pen, a
full-resolution fovea and a pooled surround, with the surround's planes hand-made (missing and
excess ink), raw, or learned (``LearnedSurround``). ``EndPointHead`` is a convolutional head
after the actor's MLP that slides pen-down end points onto the target line the fovea shows.
Both are network choices the env's config holds (``CommanderConfig.ego_surround``,
``end_point_head``), so that a checkpoint's config rebuilds its actor.
"""

from __future__ import annotations

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp

from ddhrl.commander.config import CANVAS, PEN, TARGET, CommanderConfig


def canvas_and_target(obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The canvas ``V`` and target ``I`` planes of (a batch of) observations ``(..., H, W, C)``."""
    return obs[..., CANVAS], obs[..., TARGET]

def pen_fovea(obs: jax.Array, radius: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(planes, row, col)``: the ``2 radius + 1`` square of one observation ``(H, W, C)``
    centred on the pen's pixel ``(row, col)`` (the argmax of the pen channel), planes
    ``[canvas, target, pen, inside]``, zero outside the canvas."""
    h, w = obs.shape[:2]
    pen = obs[..., PEN]
    flat = jnp.argmax(pen)
    row, col = flat // w, flat % w
    offsets = jnp.arange(-radius, radius + 1)
    planes = jnp.stack([obs[..., CANVAS], obs[..., TARGET], pen, jnp.ones_like(pen)], axis=-1)
    rows, cols = row + offsets, col + offsets
    fovea = planes[jnp.clip(rows, 0, h - 1)][:, jnp.clip(cols, 0, w - 1)]
    inside = ((rows >= 0) & (rows < h))[:, None] & ((cols >= 0) & (cols < w))[None, :]
    return fovea * inside[..., None], row, col

def egocentric_features(obs: jax.Array, fovea_radius: int = 7, pool: int = 7,
                        surround_planes: str = "ink_difference",
                        learned: jax.Array | None = None) -> jax.Array:
    """Flat pen-centred features of one observation ``(H, W, C)`` (the "ego" SAC encoder).

    Strokes are relative to the pen, so the policy's job is nearly translation-equivariant:
    "draw toward missing ink near the pen". Re-centring the view on the pen (located by the
    argmax of the pen channel) hands an MLP that structure instead of making it learn where
    the pen is. Two views of the canvas translated so the pen's pixel is the centre, zero
    outside the canvas, with an ``inside`` plane marking the canvas (1407 features at 42 px):

    * fovea: the ``2 r + 1`` square around the pen at full resolution, planes ``[canvas,
      target, pen, inside]`` (the pen plane's bump gives the sub-pixel position);
    * surround: the whole ``(2H - 1) x (2W - 1)`` pen-centred window, average-pooled in
      ``pool`` x ``pool`` cells symmetric about the pen, planes ``[missing ink = relu(I - V),
      excess ink = relu(V - I), inside]``: where to go next. With ``surround_planes="raw"`` the
      planes are ``[canvas, target, inside]``: no hand-made difference, the network forms it;
      with ``"learned"`` they are ``learned`` ``(H, W, K)`` (``LearnedSurround``'s maps) and
      ``inside``.
    """
    h, w = obs.shape[:2]
    canvas_, pen, target = obs[..., CANVAS], obs[..., PEN], obs[..., TARGET]
    fovea, row, col = pen_fovea(obs, fovea_radius)
    # An odd number of cells covering 2n - 1 pixels, the middle one centred on the pen.
    cells_h, cells_w = (2 * ((n + pool - 1) // (2 * pool)) + 1 for n in (2 * h - 1, 2 * w - 1))
    if surround_planes == "learned":
        if learned is None or learned.shape[:2] != (h, w):
            raise ValueError(f"surround 'learned' needs maps of shape ({h}, {w}, K)")
        ink = jnp.concatenate([learned, jnp.ones_like(pen)[..., None]], axis=-1)
    elif surround_planes == "raw":
        ink = jnp.stack([canvas_, target, jnp.ones_like(pen)], axis=-1)
    else:
        ink = jnp.stack([jax.nn.relu(target - canvas_), jax.nn.relu(canvas_ - target),
                         jnp.ones_like(pen)], axis=-1)

    def cells(centre, n_cells, n):  # (n_cells, n) membership of pixels in the cells
        first = centre - (n_cells // 2) * pool - pool // 2 + pool * jnp.arange(n_cells)
        pixels = jnp.arange(n)
        return ((pixels >= first[:, None]) & (pixels < first[:, None] + pool)).astype(ink.dtype)

    # Membership matmuls, not a gathered window of a padded canvas or a summed-area table:
    # XLA's batched gathers and cumsum on a CPU make those several times slower.
    sums = jnp.einsum("ai,ijc,bj->abc", cells(row, cells_h, h), ink, cells(col, cells_w, w))
    surround = sums / pool**2
    return jnp.concatenate([fovea.reshape(-1), surround.reshape(-1)])

class LearnedSurround(nn.Module):
    """The "ego" features with a learned surround, on a batch of observations ``(N, H, W, C)``.

    The hand-made missing and excess ink, ``relu(I - V)`` and ``relu(V - I)``, are two maps of
    one 1 x 1 convolution of canvas and target followed by a relu. Here ``maps`` such maps,
    ``relu(W [V, I] + b)``, are learned with the networks and pooled about the pen as the
    hand-made ones are, so that the encoder sees only the raw channels; pooling the raw planes
    themselves (``"raw"``) instead loses which ink is missing where missing and excess ink share
    a cell.

    With ``signed``, ``maps / 2`` linear maps ``z`` give ``[relu(z), relu(-z)]`` (a concatenated
    relu; the hand-made pair is ``z = I - V``). A plain relu map of inputs in [0, 1] is dead
    wherever both its weights are negative, and one sign of a difference says nothing of the
    other; a signed pair is never dead and carries each difference and its opposite.
    """

    maps: int = 4
    signed: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        if self.signed and self.maps % 2:
            raise ValueError(f"a signed LearnedSurround needs an even number of maps, "
                             f"got {self.maps}")
        raw = jnp.stack([obs[..., CANVAS], obs[..., TARGET]], axis=-1)
        linear = nn.Dense(self.maps // 2 if self.signed else self.maps, name="pointwise")(raw)
        learned = nn.relu(jnp.concatenate([linear, -linear], axis=-1) if self.signed else linear)
        return jax.vmap(lambda o, m: egocentric_features(o, surround_planes="learned",
                                                         learned=m))(obs, learned)

def ego_features(config: CommanderConfig):
    """The "ego" encoder's features under ``config``: one observation -> flat features, or for
    a learned surround the ``LearnedSurround`` module on a batch (one function or module per
    surround, so networks built twice from one config compare equal)."""
    if config.ego_surround in ("learned", "learned_signed"):
        return LearnedSurround(signed=config.ego_surround == "learned_signed")
    return _EGO_FEATURES[config.ego_surround]

_EGO_FEATURES = {name: functools.partial(egocentric_features, surround_planes=name)
                 for name in ("ink_difference", "raw")}

class EndPointHead(nn.Module):
    """Moves the end points of an actor's pen-down strokes onto what the fovea shows.

    An MLP on flat features places an end point to about a pixel; pixel L2 on 1.5 px lines
    needs a fraction of one. This head is convolutional on the pen-centred fovea
    (``pen_fovea``'s planes plus a Gaussian bump at the MLP's proposed end point), so that
    "slide the end point onto the nearby target line" is the same computation wherever it
    happens, and reads its output off as a soft-argmax: the mean pixel position under
    ``softmax(score + log bump)``. The score layer starts at zero, so the head starts as
    (nearly) the identity. The pen's sub-pixel position is the centroid of the pen plane's
    bump. Maps pre-tanh ``loc (..., 3)`` for observations ``(..., H, W, C)`` to ``loc``;
    pen-up strokes (``loc[0] <= 0``) and the pen-down flag pass through."""

    half_size: float
    radius: int = 7
    channels: tuple[int, ...] = (32, 32, 32)

    @nn.compact
    def __call__(self, obs: jax.Array, loc: jax.Array) -> jax.Array:
        flat_obs = obs.astype(jnp.float32).reshape((-1, *obs.shape[-3:]))
        flat_loc = loc.reshape((-1, loc.shape[-1]))
        planes = jax.vmap(pen_fovea, in_axes=(0, None))(flat_obs, self.radius)[0]
        grid = jnp.arange(-self.radius, self.radius + 1, dtype=jnp.float32)
        gx, gy = grid[None, None, :], grid[None, :, None]

        def centroid(weights):  # (N, 2r+1, 2r+1) -> (N, 2) fovea x, y
            return jnp.stack([jnp.sum(weights * gx, (1, 2)), jnp.sum(weights * gy, (1, 2))],
                             -1) / jnp.sum(weights, (1, 2))[:, None]

        pen_at = centroid(planes[..., 2])
        proposal = jnp.tanh(flat_loc[:, 1:])  # image y grows down, the action's dy up
        aim = pen_at + jnp.stack([proposal[:, 0], -proposal[:, 1]], -1) * self.half_size
        log_bump = -0.5 * ((gx - aim[:, 0, None, None]) ** 2 + (gy - aim[:, 1, None, None]) ** 2)
        x = jnp.concatenate([planes, jnp.exp(log_bump)[..., None]], -1)
        for i, width in enumerate(self.channels):
            x = nn.relu(nn.Conv(width, (3, 3), padding="SAME", name=f"conv_{i}")(x))
        score = nn.Conv(1, (1, 1), kernel_init=nn.initializers.zeros, name="score")(x)[..., 0]
        weights = jax.nn.softmax((score + log_bump).reshape(len(x), -1), -1).reshape(score.shape)
        offset = (centroid(weights) - pen_at) / self.half_size
        end = jnp.clip(jnp.stack([offset[:, 0], -offset[:, 1]], -1), -HEAD_EDGE, HEAD_EDGE)
        xy = jnp.where(flat_loc[:, :1] > 0, jnp.arctanh(end), flat_loc[:, 1:])
        return jnp.concatenate([flat_loc[:, :1], xy], -1).reshape(loc.shape)

HEAD_EDGE = 1.0 - 1e-4
"""``EndPointHead`` keeps end points this far inside the square, so their ``arctanh`` is finite."""

def action_head(config: CommanderConfig) -> EndPointHead | None:
    """The actor's head after its MLP under ``config`` (``end_point_head``), or None."""
    return EndPointHead(config.half_size) if config.end_point_head else None
