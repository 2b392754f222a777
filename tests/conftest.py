"""Test-session configuration: float64 and strict dtype promotion, as in diffrax's test suite.

The package never flips JAX's configuration at import; the tests (and the command) do. It only adds its
XLA CPU loop option to ``XLA_FLAGS`` (:mod:`formation_jax._xla_flags`), which must happen before the first
computation: hence the import here, before any test module runs.
"""

import os

# the commands turn on the persistent compilation cache (and, for simulate and montecarlo, equinox's checks as NaN
# outputs) for the rest of their process: not in this shared test process, where main() is called in-process.
# tests/test_cache.py runs the commands in subprocesses with their own cache directories.
os.environ["FORMATION_JAX_CACHE_DIR"] = "off"

import jax  # noqa: E402

import formation_jax  # noqa: F401  (sets the XLA CPU option before JAX creates its backends)

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
