"""ddhrl: deep decoupled hierarchical RL for a robotic sketching agent ("From Scratch to Sketch").

A Commander (SAC) sketches a target on an imaginary canvas, one straight stroke at a time; a
Stroker (SAC) moves a UR5e holding a spring-mounted pen to each stroke's end; deployment
composes the two and keeps the Commander's canvas in step with the pen by forward kinematics.

Packages, each importing only those listed before it (``tests/test_imports.py``):

* ``core``: canvas, geometry, env protocol, sketch quality, checkpoints, metrics, outputs.
* ``data``: target drawings (``data.load(spec)``): builtin doodles, Quick, Draw!, files.
* ``sac``: Soft Actor-Critic in JAX and the run driver both trainers use.
* ``commander``: the Commander's env, encoders, discriminator reward, training and refinement.
* ``stroker``: the Stroker's arm, scene, env (Eq. 2), physics engines and training.
* ``deploy``: the composed agent: loading a pair, the rollout, evaluation, robot programs.
* ``recipes``: how every model was made: the named training recipes and the shipped pairs'
  stages (``reproduce``).
* ``cli``: the commands, ``python -m ddhrl.cli.<name>``.
"""
