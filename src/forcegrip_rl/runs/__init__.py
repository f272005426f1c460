"""Run management: a run directory is the run.

``<run dir>/`` holds ``config.toml`` (the resolved config), ``run.json`` (the run's id, the path it
was created at and, for a copy, the run it was forked from), ``log.csv`` (one row per epoch),
``checkpoints/epoch_XXXXXX.pt``, ``wandb/`` and ``.lock`` (held by the one training that writes
there). Every file is replaced atomically (``files``); checkpoints are found, checked and loaded by
``checkpoints`` (the newest readable one when the latest is corrupt); ``directory`` owns the lock
and the run's identity; ``log`` the CSV log and wandb; ``stop`` turns SIGINT/SIGTERM into a stop at
the end of the epoch; ``guard`` stops a run whose numbers turned non-finite; ``output`` keeps the
console quiet.
"""

from forcegrip_rl.runs.checkpoints import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    ResumePoint,
    find_checkpoint,
    list_checkpoints,
    load_checkpoint,
    resume_point,
    run_dir_of,
    save_checkpoint,
)
from forcegrip_rl.runs.directory import RunDirectory
from forcegrip_rl.runs.errors import RunError, RunLockedError
from forcegrip_rl.runs.files import aside_path, atomic_write, same_path, strict_json, utc_stamp, write_json
from forcegrip_rl.runs.guard import NonFiniteError, check_finite
from forcegrip_rl.runs.log import CSVLog, init_wandb
from forcegrip_rl.runs.output import notice, quiet_warp
from forcegrip_rl.runs.rng import global_rng_state, preserved_rng, rng_state, set_global_rng_state, set_rng_state
from forcegrip_rl.runs.stop import GracefulStop, StopNow

__all__ = [
    "CHECKPOINT_FORMAT",
    "CSVLog",
    "CheckpointError",
    "GracefulStop",
    "NonFiniteError",
    "ResumePoint",
    "RunDirectory",
    "RunError",
    "RunLockedError",
    "StopNow",
    "aside_path",
    "atomic_write",
    "check_finite",
    "find_checkpoint",
    "global_rng_state",
    "init_wandb",
    "list_checkpoints",
    "load_checkpoint",
    "notice",
    "preserved_rng",
    "quiet_warp",
    "resume_point",
    "rng_state",
    "run_dir_of",
    "same_path",
    "save_checkpoint",
    "set_global_rng_state",
    "set_rng_state",
    "strict_json",
    "utc_stamp",
    "write_json",
]
