"""The XLA CPU option set at import (formation_jax._xla_flags)."""

import os
import warnings

import pytest

from formation_jax import _xla_flags as xf

ENTRY = f"{xf.OPTION}={xf.THRESHOLD_BYTES}"


def test_active_in_this_process():
    # conftest imports the package before any computation, so the option reached XLA_FLAGS in time
    assert f"--xla_backend_extra_options={ENTRY}" in os.environ["XLA_FLAGS"].split()


@pytest.mark.parametrize("flags, expected", [
    ("", f"--xla_backend_extra_options={ENTRY}"),
    ("--xla_force_host_platform_device_count=2",
     f"--xla_force_host_platform_device_count=2 --xla_backend_extra_options={ENTRY}"),
    # joins an existing extra-options list instead of adding a second flag that would replace it
    ("--xla_backend_extra_options=foo=1 --a=b", f"--xla_backend_extra_options={ENTRY},foo=1 --a=b"),
    # the user's own threshold is kept
    (f"--xla_backend_extra_options={xf.OPTION}=5", f"--xla_backend_extra_options={xf.OPTION}=5"),
])
def test_with_option(flags, expected):
    assert xf.with_option(flags) == expected


@pytest.mark.parametrize("version, changes", [((0, 10), True), ((0, 7), True), ((0, 6), False), ((0, 11), False),
                                             ((1, 0), False)])
def test_gated_by_the_measured_jaxlib_versions(version, changes):
    env = {"XLA_FLAGS": "--a=b"}
    assert xf.apply(env, version=version) is changes
    assert env["XLA_FLAGS"] == (f"--a=b --xla_backend_extra_options={ENTRY}" if changes else "--a=b")


def test_installed_jaxlib_is_read_from_its_metadata():
    import jaxlib

    assert not xf.measured(None)  # an unknown version is not one that was measured
    assert xf.jaxlib_version() == tuple(int(x) for x in jaxlib.__version__.split(".")[:2])


def test_no_private_jax_import():
    import inspect

    assert "jax._src" not in inspect.getsource(xf)


@pytest.mark.parametrize("value, changes", [("1", False), ("yes", False), ("0", True), ("", True)])
def test_opt_out(value, changes):
    env = {xf.OPT_OUT: value}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert xf.apply(env, version=xf.MEASURED[1]) is changes
    assert ("XLA_FLAGS" in env) is changes
    if changes:
        assert env["XLA_FLAGS"] == f"--xla_backend_extra_options={ENTRY}"


def test_already_set_is_left_alone():
    env = {"XLA_FLAGS": f"--xla_backend_extra_options={xf.OPTION}=7"}
    assert not xf.apply(env, version=xf.MEASURED[1])
    assert env["XLA_FLAGS"] == f"--xla_backend_extra_options={xf.OPTION}=7"
