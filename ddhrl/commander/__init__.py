"""The Commander (paper §III-C): SAC that sketches a target on a 42 x 42 imaginary canvas, one
straight stroke an action, 50 strokes an episode, rewarded by a learned discriminator (Eq. 1).

* ``config``: its configs (env, discriminator, training run) and presets.
* ``env``: the imaginary-canvas environment (``CommanderEnv``) and deterministic episodes.
* ``encoders``: the pen-centred ("ego") features and the end-point head of its networks.
* ``discriminator``: the SN-GAN reward ``d(V, I)``.
* ``train``: its training (``run``).
* ``refine``: test-time refinement of a sketch plan through the differentiable canvas.
* ``head``: the end-point head fitted to the policy's own episodes, corrected stroke by stroke.
"""
