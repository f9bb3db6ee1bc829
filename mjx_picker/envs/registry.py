"""Named environments: ``make_env(name, **overrides)``.

| name | arm | scene | actions |
|---|---|---|---|
| citrus_a / citrus_b / citrus_c | citrus_arm (paper A) | citrus tree, rising clutter | continuous |
| grid_ur10 | ur10 (paper B) | power-grid live-working scene | continuous |
| citrus_dense | citrus_arm | tree A, the target in a pocket of leaves opening away from the arm | continuous |
| grid_ur10_dense | ur10 | the power grid, the target in a pocket of insulating cover opening away from the arm | continuous |
| <name>_discrete | as above | as above | 2n+1 discrete (DQN) |

Probe tasks with known answers (``envs.probes``) are named ``probe_<kind>`` and
``probe_<kind>_discrete``; ``list_envs(probes=True)`` includes them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from mjx_picker import scenes
from mjx_picker._validate import ConfigError
from mjx_picker.config_utils import apply_overrides
from mjx_picker.envs.picking import EnvConfig, PickingEnv
from mjx_picker.envs.probes import PROBE_KINDS, ProbeConfig, ProbeEnv


def _citrus(max_steps: int = 100, **tree) -> EnvConfig:
    return EnvConfig(robot="citrus_arm", scene=scenes.CitrusTreeConfig(**tree), max_steps=max_steps)


# More candidate targets and IK iterations: the two-point goal of a pocket converges less often.
_HARD_IK = scenes.SolvabilityConfig(num_targets=6, ik_iterations=40)

_BASE: dict[str, Callable[[], EnvConfig]] = {
    # [reconstruction] A, B, C differ in clutter: branches, twigs and fruits.
    "citrus_a": lambda: _citrus(num_branches=(4, 6), num_twigs=(2, 4), num_fruits=(6, 10)),
    "citrus_b": lambda: _citrus(num_branches=(7, 9), num_twigs=(6, 8), num_fruits=(14, 20)),
    "citrus_c": lambda: _citrus(num_branches=(10, 12), num_twigs=(10, 14), num_fruits=(24, 32)),
    "grid_ur10": lambda: EnvConfig(robot="ur10", scene=scenes.PowerGridConfig(), max_steps=120),
    # Hard tiers: the target in a pocket whose one opening faces away from the arm's
    # start (see scenes.PocketConfig). Tree A's clutter with leaf clusters; the power
    # grid with insulating cover elements, the hole wider for the UR10's thicker wrist
    # and turned further from the start (its wrist's pruning notches the hole).
    # Their episodes are 2.5x their base envs': the way round into the pocket is long, and
    # of the certified queries the known free paths (shortcut) of 16 % and 13 % need more
    # steps than the base limit, at most 200 and 241 (benchmarks/horizon.py).
    "citrus_dense": lambda: _citrus(
        max_steps=250, num_branches=(4, 6), num_twigs=(2, 4), num_fruits=(6, 10), max_spheres=60,
        pocket=scenes.PocketConfig(num_elements=48), solvability=_HARD_IK),
    "grid_ur10_dense": lambda: EnvConfig(robot="ur10", max_steps=300, scene=scenes.PowerGridConfig(
        max_spheres=62, solvability=_HARD_IK, pocket=scenes.PocketConfig(
            num_elements=48, opening_width=(0.13, 0.15), approach_angle_deg=(90.0, 120.0)))),
}


def _split(name: str) -> tuple[str, bool]:
    return (name[: -len("_discrete")], True) if name.endswith("_discrete") else (name, False)


def env_config(name: str) -> EnvConfig | ProbeConfig:
    """The preset config of a named environment."""
    if name.startswith("probe_"):
        kind, discrete = _split(name[len("probe_"):])
        if kind not in PROBE_KINDS or (discrete and kind == "memory"):
            raise ConfigError(f"unknown environment {name!r}; known: {list_envs(probes=True)}")
        return ProbeConfig(kind=kind, discrete=discrete)
    base, discrete = _split(name)
    if base not in _BASE:
        raise ConfigError(f"unknown environment {name!r}; known: {list_envs()}")
    config = _BASE[base]()
    if discrete:
        config = dataclasses.replace(config, action_mode="discrete")
    return config


def is_hard_tier(name: str) -> bool:
    """Whether ``name``'s scenes put the target in a pocket (a hard tier): its evaluation
    queries are then certified solvable (``planners.certified_set``), not just drawn."""
    config = env_config(name)
    return isinstance(config, EnvConfig) and config.scene.pocket.enabled


def list_envs(probes: bool = False) -> list[str]:
    """Names accepted by ``make_env`` (the probe tasks too if ``probes``)."""
    names = list(_BASE) + [f"{n}_discrete" for n in _BASE]
    if probes:
        names += [f"probe_{k}" for k in PROBE_KINDS] + [f"probe_{k}_discrete" for k in PROBE_KINDS if k != "memory"]
    return sorted(names)


def make_env(name: str, **overrides) -> PickingEnv | ProbeEnv:
    """Builds a named environment, with config fields overridden by keyword.

    Example: ``make_env("citrus_b", max_steps=50, reward={"apf": "off"})``.
    """
    config = apply_overrides(env_config(name), overrides)
    if isinstance(config, ProbeConfig):
        return ProbeEnv(config, name=name)
    return PickingEnv(config, name=name)
