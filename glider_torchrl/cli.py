"""What the command-line scripts (train.py, evaluate.py, export.py, benchmarks/) share: the shipped actors'
paths and the exit on a user's error."""

from __future__ import annotations

import sys
from contextlib import contextmanager
from pathlib import Path

from .checks import ConfigError
from .rl.checkpoint import CheckpointError

MODELS = Path(__file__).resolve().parents[1] / "models"  # the repository's shipped actors (models/*/README.md)
SHIPPED = MODELS / "default" / "actors.pt"  # the default recipe's seed 0: what a script flies when given none
DAGGER = MODELS / "dagger" / "actors.pt"  # the default recipe's teacher stage alone (the clone)
REFERENCE = MODELS / "reference" / "actors.pt"  # MADDPG from scratch (experiment=scratch), the pinned regression


@contextmanager
def exit_on_user_error():
    """A bad value or a bad checkpoint ends the script with its message and exit status 2, not a traceback."""
    try:
        yield
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
