"""Experiments drive the engine: the silo protocol, its configuration, measurements and checkpoints."""

from .checkpoint import CheckpointError, checkpoints, read_checkpoint, write_checkpoint
from .config import PRESETS, Config, ConfigError, config_from_dict, load_config, merge_config
from .gas import drop_on_pile, granular_gas, reentry_positions
from .operations import Event, Measurement, On, Operation, Periodic, Trigger, thread_shares
from .silo import FLOW_COLUMNS, PHASES, RunError, RunFinished, SiloRun, run_directory_info
from .state import RunState

__all__ = ["Config", "ConfigError", "PRESETS", "load_config", "config_from_dict", "merge_config", "SiloRun", "RunError", "RunFinished",
           "run_directory_info", "PHASES", "FLOW_COLUMNS", "granular_gas", "drop_on_pile", "reentry_positions", "CheckpointError",
           "read_checkpoint", "write_checkpoint", "thread_shares", "checkpoints", "RunState", "Operation", "Measurement",
           "Trigger", "On", "Periodic", "Event"]
