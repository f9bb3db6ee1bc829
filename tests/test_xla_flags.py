import os
import subprocess
import sys

from mjx_picker import _xla


def test_flag_added_when_missing():
    env = {"XLA_FLAGS": "--xla_dump_to=/tmp/x"}
    assert _xla.apply_cpu_flags(env, jaxlib_version=(0, 9, 2))
    assert env["XLA_FLAGS"] == "--xla_dump_to=/tmp/x " + _xla.CPU_FUSION_FLAG


def test_flag_added_to_empty_environment():
    env = {}
    assert _xla.apply_cpu_flags(env, jaxlib_version=(0, 10, 2))
    assert env["XLA_FLAGS"] == _xla.CPU_FUSION_FLAG


def test_user_setting_is_never_overridden():
    env = {"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=true"}
    assert not _xla.apply_cpu_flags(env, jaxlib_version=(0, 9, 2))
    assert env["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=true"


def test_flag_not_added_where_xla_does_not_know_it():
    for version in ((0, 11, 2), (0, 6, 2), (1, 0, 0)):
        env = {}
        assert not _xla.apply_cpu_flags(env, jaxlib_version=version)
        assert "XLA_FLAGS" not in env


def test_version_parsing():
    assert _xla._parse_version("0.9.2") == (0, 9, 2)
    assert _xla._parse_version("0.11.0rc1") == (0, 11, 0)


def _flags_after_import(extra_env):
    code = "import mjx_picker, os; print(os.environ.get('XLA_FLAGS', ''))"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(extra_env)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_import_sets_flag_in_fresh_process():
    expected = _xla.flag_applies(_xla.installed_jaxlib_version())
    assert (_xla.CPU_FUSION_FLAG in _flags_after_import({})) == expected


def test_import_keeps_user_flag_in_fresh_process():
    assert _flags_after_import({"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=true"}) == (
        "--xla_cpu_use_fusion_emitters=true")


def test_add_flag_appends_once_and_keeps_the_users_value():
    env = {"XLA_FLAGS": "--xla_dump_to=/tmp/x"}
    assert _xla.add_flag(_xla.SUITE_OPT_FLAG, env)
    assert env["XLA_FLAGS"] == "--xla_dump_to=/tmp/x --xla_backend_optimization_level=0"
    assert not _xla.add_flag(_xla.SUITE_OPT_FLAG, env)  # already there: not twice
    mine = {"XLA_FLAGS": "--xla_backend_optimization_level=3"}
    assert not _xla.add_flag(_xla.SUITE_OPT_FLAG, mine) and mine["XLA_FLAGS"] == "--xla_backend_optimization_level=3"
    empty = {}
    assert _xla.add_flag(_xla.SUITE_OPT_FLAG, empty) and empty["XLA_FLAGS"] == _xla.SUITE_OPT_FLAG
