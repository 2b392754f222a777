"""Test-session configuration: float64 and strict dtype promotion, as in diffrax's test suite.

The package never flips JAX's configuration at import; the tests (and the command) do. It only adds its
XLA CPU loop option to ``XLA_FLAGS`` (:mod:`formation_jax._xla_flags`), which must happen before the first
computation: hence the import here, before any test module runs.
"""

import os

import pytest

# the commands turn on the persistent compilation cache (and, for simulate and montecarlo, equinox's checks as NaN
# outputs) for the rest of their process: not in this shared test process, where main() is called in-process.
# tests/test_cache.py runs the commands in subprocesses with their own cache directories.
os.environ["FORMATION_JAX_CACHE_DIR"] = "off"

import jax  # noqa: E402

import formation_jax  # noqa: F401  (sets the XLA CPU option before JAX creates its backends)

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")


# ---- how pytest-xdist shares the tests out (pyproject.toml: --dist loadgroup --no-loadscope-reorder)
#
# Each test file is one unit of work, run by one worker, as with --dist loadfile: its tests share the compiled
# programs of its module-level functions and fixtures. The notebooks are the exception, one unit each: every one
# runs in its own kernel process and shares nothing with the others, and together they are the longest file.
# The units are handed out in the order below, longest first (the order of the durations pytest prints at the end
# of a run on a 2-core machine), so that no long unit starts last while the other worker idles; a file not listed
# follows in collection order. A stale list costs balance only, never a result.
LONGEST_FIRST = ("test_adjoint.py", "test_distributed.py", "test_formulations.py", "test_notebooks.py[03",
                 "test_notebooks.py[04", "test_notebooks.py[06", "test_flight.py", "test_perturbed_leader_truth.py",
                 "test_perturbed_leader.py", "test_control.py", "test_notebooks.py[05", "test_montecarlo.py",
                 "test_cache.py", "test_notebooks.py[02", "test_notebooks.py[01", "test_stm.py",
                 "test_closest_approach.py", "test_inertial_truth.py")


def _unit(item) -> str:
    """The unit of work of a test: its file, or for a notebook's run, the notebook."""
    file = item.nodeid.split("::")[0]
    if item.originalname == "test_notebook_runs":
        return f"{file}[{item.callspec.id}"
    return file


def _rank(unit: str) -> int:
    """The place of ``unit`` in :data:`LONGEST_FIRST`: a file by its name, a notebook by the start of its own."""
    name = unit.rsplit("/", 1)[-1]
    for k, entry in enumerate(LONGEST_FIRST):
        if name == entry or ("[" in entry and name.startswith(entry)):
            return k
    return len(LONGEST_FIRST)


def pytest_collection_modifyitems(config, items):
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_unit(item)))
    items.sort(key=lambda item: _rank(_unit(item)))  # stable: collection order within a unit and among the rest
