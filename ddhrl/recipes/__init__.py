"""How every trained model here was made, as data the library runs.

* ``registry``: the named training recipes (a trainer, a preset, overrides, why), each run by
  ``python -m ddhrl.cli.recipes train NAME``.
* ``pairs``: the shipped pairs as multi-stage recipes (Commander training, the end-point head,
  Stroker training, seed selection on validation) and ``reproduce``, which rebuilds one with
  ``python -m ddhrl.cli.recipes reproduce PAIR --out DIR``.
"""

from ddhrl.recipes.registry import RECIPES, TRAINERS, Recipe, get, recipe_config

__all__ = ["RECIPES", "TRAINERS", "Recipe", "get", "recipe_config"]
