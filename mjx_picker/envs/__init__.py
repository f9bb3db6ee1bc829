"""Batched MJX picking environments (brax ``Env`` subclasses) and their registry."""

from mjx_picker.envs.picking import ACTION_MODES, EnvConfig, PickerState, PickingEnv
from mjx_picker.envs.probes import PROBE_KINDS, ProbeConfig, ProbeEnv
from mjx_picker.envs.registry import env_config, is_hard_tier, list_envs, make_env

__all__ = ["ACTION_MODES", "EnvConfig", "PickerState", "PickingEnv", "PROBE_KINDS", "ProbeConfig", "ProbeEnv", "env_config", "is_hard_tier", "list_envs", "make_env"]
