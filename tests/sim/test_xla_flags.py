"""The MJX CPU flag helper appends its flags without overriding a user's settings."""

import os

from jaxasm.sim import xla_flags


def test_flags_are_appended_once():
    merged = xla_flags.merged_xla_flags("--xla_force_host_platform_device_count=2")
    tokens = merged.split()
    assert tokens[0] == "--xla_force_host_platform_device_count=2"
    for flag in xla_flags.MJX_CPU_FLAGS:
        assert tokens.count(flag) == 1
    assert xla_flags.merged_xla_flags(merged) == merged  # idempotent


def test_user_setting_wins():
    user = "--xla_cpu_use_fusion_emitters=true"
    merged = xla_flags.merged_xla_flags(user).split()
    assert user in merged and "--xla_cpu_use_fusion_emitters=false" not in merged
    assert "--xla_cpu_enable_concurrency_optimized_scheduler=false" in merged
    env = {"XLA_FLAGS": user}
    assert not xla_flags.enable_mjx_cpu_flags(env)  # not in effect: the user turned it off
    assert env["XLA_FLAGS"].split()[0] == user


def test_empty_environment_and_this_process():
    env = {}
    xla_flags.enable_mjx_cpu_flags(env, jaxlib_version="0.10.2")
    assert env["XLA_FLAGS"].split() == list(xla_flags.MJX_CPU_FLAGS)
    # tests/conftest.py enabled the flags before JAX started (unless the user set their own).
    tokens = os.environ.get("XLA_FLAGS", "").split()
    for flag in xla_flags.MJX_CPU_FLAGS:
        name = flag.split("=")[0]
        assert any(t.startswith(name) for t in tokens)


def test_flags_only_for_the_measured_jaxlib_versions():
    # jaxlib 0.11.2 aborts at start-up on --xla_cpu_use_fusion_emitters (an unknown flag there).
    assert xla_flags.flags_supported("0.10.2") and xla_flags.flags_supported("0.9.0")
    assert not xla_flags.flags_supported("0.11.2")
    assert not xla_flags.flags_supported("1.0.0") and not xla_flags.flags_supported("dev")
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    assert not xla_flags.enable_mjx_cpu_flags(env, jaxlib_version="0.11.2")
    assert env == {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    env = {}
    xla_flags.enable_mjx_cpu_flags(env, jaxlib_version="0.10.2")
    assert env["XLA_FLAGS"].split() == list(xla_flags.MJX_CPU_FLAGS)
