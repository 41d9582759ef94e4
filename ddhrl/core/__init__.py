"""What every part of the sketching agent shares: the canvas, its geometry, the env protocol and
the plumbing of runs (no part of the paper of its own).

* ``geometry``: the one canvas geometry (42 px on the 21 cm drawing area) of both agents.
* ``canvas``: the differentiable stroke rasteriser and the Commander's stroke geometry.
* ``protocol``: Brax's ``Env``/``State``, the interface of every env here.
* ``quality``: how close a sketch is to its target (rel-L2, blurred rel-L2, chamfer).
* ``checkpoint``: orbax checkpoints of training states, strict config JSON, actor folders.
* ``metrics``: a run's metrics as JSONL, CSV, TensorBoard and a progress bar.
* ``outputs``: a command's outputs checked first and published whole.
* ``viz``: image grids of canvases as PNG files.
"""
