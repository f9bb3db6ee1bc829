"""Training: configs and presets, the pure loop, checkpoints, and the host driver.

``config``        TrainConfig, PERConfig, preset, MODES, CPU_RUN
``loop``          RunnerState, make_agent, make_chunk, make_evaluate, make_pools, build, make_train (pure)
``demonstrations`` Demonstrations, load, follow: training envs that follow known free paths
``checkpoints``   atomic, checksummed checkpoints of the runner state, history and config
``driver``        train, train_many, load, load_many, TrainResult (the host loop)
"""

from mjx_picker.training.checkpoints import CheckpointError, Checkpoints, CheckpointWarning
from mjx_picker.training.config import (ALGORITHMS, CPU_RUN, MODES, PRESET_ALIASES, PERConfig, TrainConfig,
                                        preset)
from mjx_picker.training.driver import (TrainingDiverged, TrainResult, default_progress, load, load_many,
                                        save_history, train, train_many)
from mjx_picker.training.loop import (RunnerState, Setup, build, check_memory, estimate_bytes, make_agent,
                                      make_chunk, make_evaluate, make_pools, make_train)

__all__ = ["ALGORITHMS", "CPU_RUN", "CheckpointError", "CheckpointWarning", "Checkpoints", "MODES", "PERConfig",
           "PRESET_ALIASES", "RunnerState", "Setup", "TrainConfig", "TrainResult", "TrainingDiverged", "build",
           "check_memory", "default_progress", "estimate_bytes", "load", "load_many", "make_agent", "make_chunk",
           "make_evaluate", "make_pools", "make_train", "preset", "save_history", "train", "train_many"]
