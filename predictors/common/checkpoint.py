"""Checkpoints: ``torch.save`` of a plain dict, loaded with ``torch.load(weights_only=True)``.

Layout (every value is a tensor, number, string, list/tuple or dict, so the safe unpickler
accepts it)::

    {
        "arch": "thomas",            # architecture name
        "version": 1,                # architecture version (bumped when parameters change)
        "config": {...},             # the model config as nested dicts (dataclasses.asdict)
        "state_dict": {...},         # model parameters and persistent buffers
        "meta": {...},               # free-form provenance (training command, epochs, ...)
        "train_state": {...},        # optional: optimizer, epoch, history (for --resume)
    }

A checkpoint of another architecture or version, or whose parameters differ from the model's
(missing, unexpected, or another shape), raises :class:`~thomas_env.errors.CheckpointError`
naming the parameter and both shapes.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn

from thomas_env.errors import CheckpointError


def save_checkpoint(
    path: str | os.PathLike,
    *,
    arch: str,
    version: int,
    config: Mapping,
    state_dict: Mapping[str, torch.Tensor],
    meta: Mapping | None = None,
    train_state: Mapping | None = None,
) -> Path:
    """Write a checkpoint atomically (temporary file, then rename); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    obj = {
        "arch": str(arch),
        "version": int(version),
        "config": dict(config),
        "state_dict": {k: v.detach().cpu().clone() for k, v in state_dict.items()},
        "meta": dict(meta or {}),
    }
    if train_state is not None:
        obj["train_state"] = dict(train_state)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | os.PathLike, *, arch: str, version: int) -> dict:
    """Load ``path`` safely and check its ``arch`` and ``version``.

    Raises:
        CheckpointError: unreadable file, not a checkpoint dict, other arch or version.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # pickle errors, truncated files, unsafe globals
        raise CheckpointError(f"{path}: cannot load checkpoint ({type(e).__name__}: {e})") from e
    if not isinstance(obj, dict) or "state_dict" not in obj:
        raise CheckpointError(f"{path}: not a thomas-env checkpoint (no 'state_dict' key)")
    got_arch = obj.get("arch")
    if got_arch != arch:
        raise CheckpointError(
            f"{path}: parameter 'arch' is {got_arch!r}, expected {arch!r} "
            "(checkpoint of another architecture)"
        )
    got_version = obj.get("version")
    if got_version != version:
        raise CheckpointError(
            f"{path}: parameter 'version' is {got_version!r}, expected {version!r} "
            f"for arch {arch!r}"
        )
    if not isinstance(obj.get("config", {}), dict):
        raise CheckpointError(f"{path}: 'config' must be a dict")
    return obj


def check_state_dict(model: nn.Module, state_dict: Mapping[str, torch.Tensor],
                     source: str = "checkpoint") -> None:
    """Raise :class:`CheckpointError` unless ``state_dict`` matches ``model`` key for key and
    shape for shape (the message names the first mismatching parameter)."""
    own = model.state_dict()
    for key, t in own.items():
        if key not in state_dict:
            raise CheckpointError(
                f"{source}: parameter {key!r} missing (model expects shape {tuple(t.shape)})"
            )
        got = state_dict[key]
        if not isinstance(got, torch.Tensor):
            raise CheckpointError(f"{source}: parameter {key!r} is {type(got).__name__}, "
                                  "not a tensor")
        if tuple(got.shape) != tuple(t.shape):
            raise CheckpointError(
                f"{source}: parameter {key!r} has shape {tuple(got.shape)}, model expects "
                f"{tuple(t.shape)}"
            )
    extra = [k for k in state_dict if k not in own]
    if extra:
        shape = tuple(state_dict[extra[0]].shape)
        raise CheckpointError(
            f"{source}: unexpected parameter {extra[0]!r} of shape {shape} "
            f"({len(extra)} unexpected in all)"
        )


def load_into(model: nn.Module, state_dict: Mapping[str, torch.Tensor],
              source: str = "checkpoint") -> nn.Module:
    """Check then load ``state_dict`` into ``model`` (strict); returns the model."""
    check_state_dict(model, state_dict, source)
    model.load_state_dict(dict(state_dict), strict=True)
    return model
