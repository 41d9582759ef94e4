"""Shared by every test: compiles made cheaper, and a persistent XLA compilation cache.

Compiling, not running, is most of what the fast tests spend: they run tiny programs once or
a few times, so ``make test`` has XLA's backend compile them at its lowest optimisation level
(about half the compile time; the programs compute the same). The slow tests (``-m slow``)
run physics and training for longer, which that level makes many times slower: they compile
as usual.

Many tests build the same tiny SAC, rollout or deployment in fresh closures, which jit
recompiles each time; the cache is keyed by the compiled program, so the second build of a
program loads it instead, in this process, the other xdist worker, and the CLI subprocesses
(which inherit the environment). It lives in ``.cache/jax`` (git-ignored) so a second
``make test`` starts warm; ``DDHRL_TEST_JAX_CACHE`` moves it.

The fuzz suites (hypothesis, marked ``fuzz``) run in both suites, derandomised so a failure
reproduces on every run: a few dozen examples a property in ``make test``, many more in
``make test-slow`` (``-m "slow or fuzz"``).
"""

from __future__ import annotations

import os
from pathlib import Path

import jax
from hypothesis import HealthCheck, settings

CACHE = Path(os.environ.get("DDHRL_TEST_JAX_CACHE",
                            Path(__file__).resolve().parents[1] / ".cache" / "jax"))
# Most of the tests' compiles take well under JAX's default threshold of a second.
MIN_COMPILE_SECONDS = 0.2
FAST_COMPILE = "--xla_backend_optimization_level=0"


FUZZ_EXAMPLES = {"fast": 25, "slow": 400}
for _name, _examples in FUZZ_EXAMPLES.items():
    settings.register_profile(_name, max_examples=_examples, deadline=None, derandomize=True,
                              suppress_health_check=[HealthCheck.too_slow])


def pytest_configure(config):
    slow_suite = config.getoption("markexpr").startswith("slow")
    settings.load_profile("slow" if slow_suite else "fast")
    # Before any test module computes anything, when XLA reads its flags; the subprocesses
    # that tests start inherit the environment.
    if not slow_suite:
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {FAST_COMPILE}".strip()
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(CACHE)
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(MIN_COMPILE_SECONDS)
    jax.config.update("jax_compilation_cache_dir", str(CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
