"""Named environments: ``make_env(name, **overrides)``.

| name | arm | scene | actions |
|---|---|---|---|
| citrus_a / citrus_b / citrus_c | citrus_arm (paper A) | citrus tree, rising clutter | continuous |
| grid_ur10 | ur10 (paper B) | power-grid live-working scene | continuous |
| <name>_discrete | as above | as above | 2n+1 discrete (DQN) |
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from mjx_picker import scenes
from mjx_picker._validate import ConfigError
from mjx_picker.config_utils import apply_overrides
from mjx_picker.envs.picking import EnvConfig, PickingEnv


def _citrus(**tree) -> EnvConfig:
    return EnvConfig(robot="citrus_arm", scene=scenes.CitrusTreeConfig(**tree))


_BASE: dict[str, Callable[[], EnvConfig]] = {
    # [reconstruction] A, B, C differ in clutter: branches, twigs and fruits.
    "citrus_a": lambda: _citrus(num_branches=(4, 6), num_twigs=(2, 4), num_fruits=(6, 10)),
    "citrus_b": lambda: _citrus(num_branches=(7, 9), num_twigs=(6, 8), num_fruits=(14, 20)),
    "citrus_c": lambda: _citrus(num_branches=(10, 12), num_twigs=(10, 14), num_fruits=(24, 32)),
    "grid_ur10": lambda: EnvConfig(robot="ur10", scene=scenes.PowerGridConfig(), max_steps=120),
}


def env_config(name: str) -> EnvConfig:
    """The preset config of a named environment."""
    base, discrete = (name[: -len("_discrete")], True) if name.endswith("_discrete") else (name, False)
    if base not in _BASE:
        raise ConfigError(f"unknown environment {name!r}; known: {list_envs()}")
    config = _BASE[base]()
    if discrete:
        config = dataclasses.replace(config, action_mode="discrete")
    return config


def list_envs() -> list[str]:
    """Names accepted by ``make_env``."""
    return sorted(list(_BASE) + [f"{n}_discrete" for n in _BASE])


def make_env(name: str, **overrides) -> PickingEnv:
    """Builds a named environment, with config fields overridden by keyword.

    Example: ``make_env("citrus_b", max_steps=50, reward={"apf": "off"})``.
    """
    config = apply_overrides(env_config(name), overrides)
    return PickingEnv(config, name=name)
