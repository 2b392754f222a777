"""Test-session configuration: float64 and strict dtype promotion, as in diffrax's test suite.

The package itself never flips global JAX configuration at import; the tests (and the command) do.
"""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
