"""XLA flags that mjx_picker applies for the user before JAX starts.

On the CPU, XLA's fusion emitters (the default from jax 0.7 on) compile MJX's
kinematics into code that runs orders of magnitude slower than the classic
emitters. The classic ones are chosen by ``--xla_cpu_use_fusion_emitters=false``.
The flag only affects the CPU backend, so it is harmless on a GPU.

A flag the user already set (either value) is never overridden: setting
``XLA_FLAGS=--xla_cpu_use_fusion_emitters=true`` keeps XLA's default.

The flag exists in jaxlib 0.7 to 0.10; jaxlib 0.11 removed it and aborts at start
on an unknown flag, so it is only added for jaxlib versions in
``FLAG_JAXLIB_RANGE``. The version is read from the package metadata, without
importing jax.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import MutableMapping
from importlib import metadata

CPU_FUSION_FLAG = "--xla_cpu_use_fusion_emitters=false"
# What the test suite compiles at (tests/conftest.py; the suite's speed probe likewise): its
# programs are small and run briefly, so LLVM's optimisation passes cost more than they save.
SUITE_OPT_FLAG = "--xla_backend_optimization_level=0"
# jaxlib versions [low, high) whose XLA knows the flag and defaults to fusion emitters.
FLAG_JAXLIB_RANGE = ((0, 7), (0, 11))


def _parse_version(text: str) -> tuple[int, ...]:
    import re

    return tuple(int(x) for x in re.findall(r"^(\d+)\.(\d+)(?:\.(\d+))?", text)[0] if x)


def installed_jaxlib_version() -> tuple[int, ...] | None:
    """The installed jaxlib's version from its metadata, or None if not installed."""
    try:
        return _parse_version(metadata.version("jaxlib"))
    except metadata.PackageNotFoundError:
        return None


def flag_applies(jaxlib_version: tuple[int, ...] | None) -> bool:
    """Whether the fusion-emitter flag is known to (and needed by) this jaxlib."""
    if jaxlib_version is None:
        return False
    low, high = FLAG_JAXLIB_RANGE
    return low <= tuple(jaxlib_version[:2]) < high


def apply_cpu_flags(environ: MutableMapping[str, str] | None = None,
                    jaxlib_version: tuple[int, ...] | None = None) -> bool:
    """Adds the CPU fusion-emitter flag to ``XLA_FLAGS`` unless the user set it.

    Args:
      environ: the environment to edit; ``os.environ`` by default.
      jaxlib_version: the jaxlib version to decide for; the installed one by default.

    Returns:
      True if the flag was added; False if the user's own setting was kept or this
      jaxlib does not know the flag.
    """
    is_process_env = environ is None
    version = installed_jaxlib_version() if jaxlib_version is None else jaxlib_version
    if not flag_applies(version) or not add_flag(CPU_FUSION_FLAG, environ):
        return False
    if is_process_env:
        _warn_if_backend_started()
    return True


def add_flag(flag: str, environ: MutableMapping[str, str] | None = None) -> bool:
    """Appends ``flag`` (``--name=value``) to ``XLA_FLAGS`` in ``environ`` (``os.environ`` by
    default) unless a value for its name is there already: the user's own setting wins.
    Returns whether it was added. XLA reads the flags when its first backend starts."""
    environ = os.environ if environ is None else environ
    flags = environ.get("XLA_FLAGS", "")
    if flag.lstrip("-").split("=", 1)[0] in flags:
        return False
    environ["XLA_FLAGS"] = f"{flags} {flag}".strip()
    return True


def _warn_if_backend_started() -> None:
    """XLA reads XLA_FLAGS when its first backend starts; warn if that happened."""
    if "jax" not in sys.modules:
        return
    try:
        from jax._src import xla_bridge  # private, so guarded

        started = bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # pragma: no cover - depends on jax internals
        return
    if started:
        warnings.warn(
            "mjx_picker was imported after JAX had started its backend, so "
            f"{CPU_FUSION_FLAG} could not take effect; on the CPU, MJX code may run "
            "thousands of times slower. Import mjx_picker before running any JAX "
            "computation, or set XLA_FLAGS yourself before starting Python.",
            RuntimeWarning,
            stacklevel=3,
        )
