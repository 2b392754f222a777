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


def test_apply_when_backends_exist_warns_and_leaves_flags():
    # this test process has computed already, so it is too late for XLA to see a new flag
    import jax.numpy as jnp

    jnp.zeros(1).block_until_ready()
    env = {"XLA_FLAGS": "--a=b"}
    with pytest.warns(UserWarning, match="imported after JAX created its backends"):
        assert not xf.apply(env)
    assert env == {"XLA_FLAGS": "--a=b"}


@pytest.mark.parametrize("value, changes", [("1", False), ("yes", False), ("0", True), ("", True)])
def test_opt_out(monkeypatch, value, changes):
    from jax._src import xla_bridge

    monkeypatch.setattr(xla_bridge, "backends_are_initialized", lambda: False)
    env = {xf.OPT_OUT: value}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert xf.apply(env) is changes
    assert ("XLA_FLAGS" in env) is changes
    if changes:
        assert env["XLA_FLAGS"] == f"--xla_backend_extra_options={ENTRY}"


def test_already_set_is_left_alone():
    env = {"XLA_FLAGS": f"--xla_backend_extra_options={xf.OPTION}=7"}
    assert not xf.apply(env)
    assert env["XLA_FLAGS"] == f"--xla_backend_extra_options={xf.OPTION}=7"
