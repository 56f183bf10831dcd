"""Atomic, code-free checkpoints.

Files are written to a temporary file in the same directory and renamed over the target, so a
kill during a save leaves the previous good file. They hold plain data only (tensors, numbers,
strings, lists, dicts) and are read with `torch.load(weights_only=True)`: a file that carries any
other pickled object is refused, never executed.
"""
from __future__ import annotations

import os
import pickle
import tempfile
from pathlib import Path

import torch

ACTORS_FORMAT = "glider-torchrl/actors/v1"  # actors.pt: actor weights and how to rebuild them, no critic


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt, unsafe or does not match the requested setup."""


def atomic_save(obj, path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def safe_load(path, map_location="cpu"):
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(
            f"refused to load {path}: it holds objects other than plain tensors, numbers and strings "
            f"(weights_only=True): {str(e).splitlines()[0]}") from e
    except Exception as e:
        raise CheckpointError(f"corrupt or unreadable checkpoint {path}: {type(e).__name__}: {e}") from e
