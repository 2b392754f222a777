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


# ---- the long tier: outside the default run (and so outside .ci/run), run with `pytest -m long` (every test:
# `pytest -m "long or not long"`). Each one repeats, on another form, tableau, model or campaign path, a check that
# stays in the default run (and four of the seven notebooks); together they are about half of the suite's time on
# a 2-core machine (the durations of `pytest --durations=0` on it), which keeps the default run under 20 minutes.
LONG = (
    "tests/test_adjoint.py::test_other_tableau_and_vmap",  # Dopri5 and vmap; Tsit5 is checked in the default run
    "tests/test_adjoint.py::test_whole_scenario_gradient_matches_forward_mode",  # every leaf; the gains stay
    "tests/test_adjoint.py::test_a_diffrax_adjoint_dispatched_by_the_package_and_batched_through_simulate",
    "tests/test_cache.py::test_tune_command_is_cached_and_a_failed_solve_is_a_clear_error",  # simulate's stays
    "tests/test_cache.py::test_no_cache_and_off_give_the_same_bytes",  # cold/warm/no-cache bytes stay
    "tests/test_perturbed_leader.py::test_reverse_mode_matches_central_differences",  # forward = reverse stays
    "tests/test_perturbed_leader.py::test_tracking_cost_and_its_gradient_with_a_perturbed_leader",
    "tests/test_perturbed_leader_truth.py::test_perturbed_free_leader_matches_inertial_truth[absolute-form2",
    "tests/test_perturbed_leader_truth.py::test_perturbed_free_leader_matches_inertial_truth[absolute-form3",
    "tests/test_perturbed_leader_truth.py::test_perturbed_free_leader_matches_inertial_truth[absolute-form4",
    "tests/test_perturbed_leader_truth.py::test_perturbed_lvlh_leader_matches_inertial_truth[absolute-form4",
    "tests/test_montecarlo.py::test_command_killed_part_way_resumes_to_the_same_bytes",  # the API's resume stays
    "tests/test_montecarlo.py::test_four_cpu_devices_give_the_same_results_to_rounding",  # test_distributed stays
    "tests/test_closest_approach.py::test_gradient_against_central_differences",
    "tests/test_closest_approach.py::test_perturbed_leader_against_a_fine_grid",
    "tests/test_control.py::test_cost_gradient_matches_finite_differences_and_forward_mode[passivity",  # pd stays
    "tests/test_formulations.py::test_trajectory_gradient_through_absolute_form_4",
    "tests/test_formulations.py::test_free_leader_matches_relative_and_truth[absolute-form2",
    "tests/test_stm.py::test_twelve_by_twelve_with_the_attitude",
    "tests/test_stm.py::test_every_model_gives_the_same_stm[absolute",  # relative-eci stays
    "tests/test_figure_process.py::test_the_child_writes_what_this_process_draws[True",  # [False] stays
    "tests/test_model.py::test_model_grads",
    "tests/test_notebooks.py::test_notebook_runs[04_model_forms.ipynb",
    "tests/test_notebooks.py::test_notebook_runs[06_formation_design.ipynb",
    "tests/test_flight.py::test_tune_lowers_the_cost_through_schmitt_pulses_and_wheels",  # the gradient test stays
    "tests/test_flight.py::test_every_model_flies_the_same_loop[absolute-4",  # absolute form 1 stays
    # the same checks on the other models, forms and campaign paths (one of each family stays in the default run)
    "tests/test_adjoint.py::test_discrete_adjoint_through_simulate_matches_recursive_checkpointing",  # segmented
    "tests/test_adjoint.py::test_tune_takes_any_optax_optimizer",
    "tests/test_cache.py::test_montecarlo_command_cold_warm_and_without_cache_write_the_same_bytes",  # distributed
    "tests/test_closest_approach.py::test_monte_carlo_min_separation_and_keep_out",
    "tests/test_closest_approach.py::test_buffer_overflow_equals_the_all_pairs_search",
    "tests/test_closest_approach.py::test_every_model_reports_the_same_closest_approach[absolute",
    "tests/test_closest_approach.py::test_every_model_reports_the_same_closest_approach[relative-eci",
    "tests/test_perturbed_leader_truth.py::test_monte_carlo_samples_match_the_inertial_truth",
    "tests/test_perturbed_leader_truth.py::test_perturbed_free_leader_matches_inertial_truth[relative-eci-sso",
    "tests/test_perturbed_leader_truth.py::test_perturbed_free_leader_matches_inertial_truth[absolute-form1-sso",
    "tests/test_perturbed_leader.py::test_monte_carlo_with_a_perturbed_leader",
    "tests/test_perturbed_leader.py::test_forward_mode_matches_reverse_mode",
    "tests/test_stm.py::test_perturbed_against_central_differences",
    "tests/test_stm.py::test_every_model_gives_the_same_stm[relative-eci",
    "tests/test_formulations.py::test_free_leader_matches_relative_and_truth[relative-eci",
    "tests/test_formulations.py::test_free_leader_matches_relative_and_truth[absolute-form4-offset",
    "tests/test_formulations.py::test_vector_field_gradients[absolute-form1-free",
    "tests/test_formulations.py::test_vector_field_gradients[relative-eci-free",
    "tests/test_formulations.py::test_lvlh_leader_with_gravity_gradient_matches_relative_and_truth[absolute-form3",
    "tests/test_montecarlo_flight.py::test_shared_stepping_runs_held_commands_and_burns_as_independent_stepping",
    "tests/test_figure_process.py::test_children_make_their_figures_ahead_and_draw_the_same_files",
    "tests/test_inertial_truth.py::test_relative_model_matches_inertial_truth[e0.2-lvlh-tumbling",
    # notebooks 01 and 03 stay in the default run; every notebook runs in the full one
    "tests/test_notebooks.py::test_notebook_runs[02_monte_carlo.ipynb",
    "tests/test_notebooks.py::test_notebook_runs[05_perturbed_leader.ipynb",
    "tests/test_notebooks.py::test_notebook_runs[07_flight_software.ipynb",
)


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
        if item.nodeid.startswith(LONG):
            item.add_marker(pytest.mark.long)
    items.sort(key=lambda item: _rank(_unit(item)))  # stable: collection order within a unit and among the rest
