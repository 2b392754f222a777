"""The XLA CPU option set at import (formation_jax._xla_flags)."""

import os
import warnings

import pytest

from formation_jax import _xla_flags as xf

ENTRY = f"{xf.OPTION}={xf.THRESHOLD_BYTES}"
FUSION = f"--{xf.FUSION_OPTION}=false"


def test_active_in_this_process():
    # conftest imports the package before any computation, so the option reached XLA_FLAGS in time
    assert f"--xla_backend_extra_options={ENTRY}" in os.environ["XLA_FLAGS"].split()
    assert (FUSION in os.environ["XLA_FLAGS"].split()) is xf.measured(xf.jaxlib_version(), xf.FUSION_MEASURED)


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


@pytest.mark.parametrize("version, added", [((0, 10), f"--xla_backend_extra_options={ENTRY} {FUSION}"),
                                           ((0, 7), f"--xla_backend_extra_options={ENTRY}"), ((0, 6), None),
                                           ((0, 11), None), ((1, 0), None)])
def test_gated_by_the_measured_jaxlib_versions(version, added):
    # each option only where it was measured: XLA aborts on a flag its version does not know
    env = {"XLA_FLAGS": "--a=b"}
    assert xf.apply(env, version=version) is (added is not None)
    assert env["XLA_FLAGS"] == ("--a=b" if added is None else f"--a=b {added}")


@pytest.mark.parametrize("flags, expected", [
    ("", FUSION),
    ("--a=b", f"--a=b {FUSION}"),
    (f"--{xf.FUSION_OPTION}=true", f"--{xf.FUSION_OPTION}=true"),  # the user's own choice is kept
])
def test_with_fusion_option(flags, expected):
    assert xf.with_fusion_option(flags) == expected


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
        assert env["XLA_FLAGS"] == f"--xla_backend_extra_options={ENTRY} {FUSION}"


def test_already_set_is_left_alone():
    env = {"XLA_FLAGS": f"--xla_backend_extra_options={xf.OPTION}=7 --{xf.FUSION_OPTION}=true"}
    assert not xf.apply(env, version=xf.MEASURED[1])
    assert env["XLA_FLAGS"] == f"--xla_backend_extra_options={xf.OPTION}=7 --{xf.FUSION_OPTION}=true"
    # one of the two set by the user: the other is still added
    env = {"XLA_FLAGS": f"--xla_backend_extra_options={xf.OPTION}=7"}
    assert xf.apply(env, version=xf.MEASURED[1])
    assert env["XLA_FLAGS"] == f"--xla_backend_extra_options={xf.OPTION}=7 {FUSION}"
