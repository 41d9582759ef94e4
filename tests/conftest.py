"""Shared by every test: compiles made cheaper, and a persistent XLA compilation cache.

Compiling, not running, is most of what the tests spend: they run tiny programs once or a
few times, so XLA's backend compiles them at its lowest optimisation level (about half the
compile time; the programs compute the same).

Many tests build the same tiny SAC, rollout or deployment in fresh closures, which jit
recompiles each time; the cache is keyed by the compiled program, so the second build of a
program loads it instead, in this process, the other xdist worker, and the CLI subprocesses
(which inherit the environment). It lives in ``.cache/jax`` (git-ignored) so a second
``make test`` starts warm; ``DDHRL_TEST_JAX_CACHE`` moves it.
"""

from __future__ import annotations

import os
from pathlib import Path

CACHE = Path(os.environ.get("DDHRL_TEST_JAX_CACHE",
                            Path(__file__).resolve().parents[1] / ".cache" / "jax"))
os.environ["XLA_FLAGS"] = " ".join(
    [os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0"]).strip()
os.environ["JAX_COMPILATION_CACHE_DIR"] = str(CACHE)
# Most of the tests' compiles take well under JAX's default threshold of a second.
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.2"

import jax  # noqa: E402  (after the environment, which configures it on import)

jax.config.update("jax_compilation_cache_dir", str(CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
