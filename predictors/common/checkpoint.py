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

:func:`load_checkpoint_model` is how every predictor builds its model from a checkpoint, in an
order that never lets a file make it allocate much before it is known to be sound:

1. :func:`read_checkpoint`: the safe loader (``weights_only=True``); a file it cannot read
   (missing, a directory, empty, truncated, corrupted, not a ``torch.save`` file, or holding
   objects the safe loader refuses) raises a one-line :class:`CheckpointError` naming the file
   and the reason, never torch's advice to load it unsafely;
2. the config is built field by field (:func:`predictors.common.fields.config_from_dict`):
   type and range of every field (``encoder.hidden`` at most 2048, ...) before any tensor;
3. the model is built on the ``meta`` device (no memory) and its parameter shapes compared
   with the state_dict, so a config that does not match the file's parameters is refused
   before the real model is built (which is then no larger than the parameters just loaded);
4. the real model is built and the parameters loaded (strict).
"""

from __future__ import annotations

import os
import pickle
import re
import shutil
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path

import torch
from torch import nn

from predictors.common.fields import config_from_dict
from thomas_env.errors import CheckpointError, ThomasEnvError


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


def copy_checkpoint(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy checkpoint ``src`` to ``dst`` byte for byte, written as :func:`save_checkpoint`
    writes (its folder made, a temporary file renamed); returns ``dst``. A no-op where both
    are the same file."""
    dst = Path(dst)
    if dst.resolve() == Path(src).resolve():
        return dst
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)
    return dst


def _first_sentence(text: str, limit: int = 160) -> str:
    """The first line of ``text`` without torch's advice: no sentence that mentions loading
    with ``weights_only`` off, at most ``limit`` characters."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", text)
    line = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    parts = [p for p in re.split(r"(?<=\.)\s+", line)
             if "weights_only" not in p.lower() and "weights only" not in p.lower()]
    line = " ".join(parts).strip() or "no details"
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _load_failure(path: Path, e: BaseException) -> CheckpointError:
    """A one-line :class:`CheckpointError` for ``torch.load``'s exception ``e``."""
    msg = str(e)
    if isinstance(e, pickle.UnpicklingError):
        detail = msg.split("WeightsUnpickler error:", 1)[-1]
        detail = detail.split("Check the documentation of torch.load", 1)[0]
        glob = re.search(r"Unsupported global: GLOBAL (\S+)", detail)
        if glob:
            return CheckpointError(
                f"{path}: not a thomas-env checkpoint (it holds objects the safe loader "
                f"refuses: {glob.group(1)})")
        return CheckpointError(f"{path}: not a thomas-env checkpoint (not a file the safe "
                               f"loader can read: {_first_sentence(detail)})")
    if isinstance(e, EOFError):
        return CheckpointError(f"{path}: not a thomas-env checkpoint (the file ends too early: "
                               "truncated)")
    if isinstance(e, OSError):
        return CheckpointError(f"{path}: cannot read checkpoint file "
                               f"({e.strerror or _first_sentence(msg)})")
    if isinstance(e, RuntimeError):
        zipped = re.search(r"PytorchStreamReader failed ([^.]*)", msg)
        if zipped:
            return CheckpointError(f"{path}: not a thomas-env checkpoint (truncated or "
                                   f"corrupted file: {zipped.group(1).strip()})")
        enforce = re.match(r"\[enforce fail at [^\]]*\]\s*\.?\s*(.*)", msg, re.S)
        if enforce:
            return CheckpointError(f"{path}: not a thomas-env checkpoint (a zip archive but "
                                   f"not a torch.save file: {_first_sentence(enforce.group(1))})")
    return CheckpointError(f"{path}: not a thomas-env checkpoint (cannot be read: "
                           f"{type(e).__name__}: {_first_sentence(msg)})")


def _safe_load(path: Path) -> object:
    """``torch.load(path, weights_only=True)`` on CPU, every failure a one-line
    :class:`CheckpointError` naming the file (see :func:`read_checkpoint`)."""
    if path.is_dir():
        raise CheckpointError(f"{path}: is a directory, not a checkpoint file")
    if not path.exists():
        raise CheckpointError(f"{path}: checkpoint file not found")
    if not path.is_file():
        raise CheckpointError(f"{path}: not a regular file, not a checkpoint")
    try:
        size = path.stat().st_size
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read checkpoint file ({e.strerror})") from e
    if size == 0:
        raise CheckpointError(f"{path}: empty file (0 bytes), not a checkpoint")
    try:
        with warnings.catch_warnings():
            # torch warns about pickle protocols it may not support; the error says enough
            warnings.simplefilter("ignore")
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # pickle errors, truncated files, unsafe globals, zip garbage
        raise _load_failure(path, e) from e


def checkpoint_meta(path: str | os.PathLike) -> dict:
    """The ``meta`` dict of the checkpoint ``path`` (provenance: training command, data,
    ``train_config``, ...), read with the safe loader; ``{}`` when it has none.

    Raises:
        CheckpointError: as :func:`read_checkpoint` for a file it cannot read, or a file that
            is not a checkpoint dict or whose ``meta`` is not a dict.
    """
    path = Path(path)
    obj = _safe_load(path)
    if not isinstance(obj, dict) or "state_dict" not in obj:
        raise CheckpointError(f"{path}: not a thomas-env checkpoint")
    meta = obj.get("meta", {})
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: 'meta' must be a dict, got {type(meta).__name__}")
    return meta


def read_checkpoint(path: str | os.PathLike, *, arch: str, version: int) -> dict:
    """Load ``path`` safely (``torch.load(weights_only=True)``) and check its layout, ``arch``
    and ``version``.

    Raises:
        CheckpointError: one line naming the file: not found, a directory, empty, truncated or
            corrupted, not a ``torch.save`` file, holding objects the safe loader refuses, not
            a checkpoint dict, other arch or version.
    """
    path = Path(path)
    obj = _safe_load(path)
    if not isinstance(obj, dict) or "state_dict" not in obj:
        what = "a dict without a 'state_dict' key" if isinstance(obj, dict) else \
            f"a {type(obj).__name__}, not a dict"
        raise CheckpointError(f"{path}: not a thomas-env checkpoint (it holds {what})")
    got_arch = obj.get("arch")
    if not isinstance(got_arch, str) or got_arch != arch:
        raise CheckpointError(
            f"{path}: parameter 'arch' is {got_arch!r}, expected {arch!r} "
            "(checkpoint of another architecture)"
        )
    got_version = obj.get("version")
    if type(got_version) is not int or got_version != version:
        raise CheckpointError(
            f"{path}: parameter 'version' is {got_version!r}, expected {version!r} "
            f"for arch {arch!r}"
        )
    if not isinstance(obj.get("config", {}), dict):
        raise CheckpointError(f"{path}: 'config' must be a dict, got "
                              f"{type(obj['config']).__name__}")
    sd = obj["state_dict"]
    if not isinstance(sd, Mapping) or not all(isinstance(k, str) for k in sd):
        raise CheckpointError(f"{path}: 'state_dict' must be a dict of parameter names to "
                              f"tensors, got {type(sd).__name__}")
    if not isinstance(obj.get("meta", {}), dict):
        raise CheckpointError(f"{path}: 'meta' must be a dict, got "
                              f"{type(obj['meta']).__name__}")
    return obj


def load_checkpoint_model(path: str | os.PathLike, model_cls: type, config_cls: type, *,
                          from_dict: Callable[[dict], object] | None = None
                          ) -> tuple[nn.Module, dict]:
    """Build ``model_cls(config)`` from checkpoint ``path`` (see the module docstring).

    Args:
        path: the checkpoint.
        model_cls: an ``nn.Module`` class with ``arch`` and ``version`` class attributes,
            built as ``model_cls(config)``.
        config_cls: its frozen config dataclass.
        from_dict: ``dict -> config`` (default :func:`~predictors.common.fields.config_from_dict`
            of ``config_cls``).

    Returns:
        (model in eval mode with the checkpoint's parameters, the checkpoint's ``meta``).

    Raises:
        CheckpointError: naming the file and what is wrong (unreadable file, other
            arch/version, a config field of the wrong type or out of range with its path and
            allowed range, a parameter missing, unexpected or of another shape).
    """
    path = Path(path)
    ck = read_checkpoint(path, arch=model_cls.arch, version=model_cls.version)
    try:
        if from_dict is None:
            cfg = config_from_dict(config_cls, ck.get("config", {}))
        else:
            cfg = from_dict(ck.get("config", {}))
    except ThomasEnvError as e:
        raise CheckpointError(f"{path}: {e}") from e
    state_dict = ck["state_dict"]
    shapes = meta_model(model_cls, cfg)
    if shapes is not None:
        check_state_dict(shapes, state_dict, source=str(path))
    model = model_cls(cfg)
    load_into(model, state_dict, source=str(path))
    return model.eval(), dict(ck.get("meta", {}))


def meta_model(model_cls: type, cfg) -> nn.Module | None:
    """``model_cls(cfg)`` built on the ``meta`` device: the parameter shapes, no memory (and the
    global random state left as it was); None if the model cannot be built there."""
    try:
        with torch.random.fork_rng(devices=[]), torch.device("meta"):
            return model_cls(cfg)
    except Exception:  # noqa: BLE001 -- the real build reports any real problem
        return None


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
        got = state_dict[extra[0]]
        what = f"of shape {tuple(got.shape)}" if isinstance(got, torch.Tensor) else \
            f"({type(got).__name__})"
        raise CheckpointError(
            f"{source}: unexpected parameter {extra[0]!r} {what} "
            f"({len(extra)} unexpected in all)"
        )


def load_into(model: nn.Module, state_dict: Mapping[str, torch.Tensor],
              source: str = "checkpoint") -> nn.Module:
    """Check then load ``state_dict`` into ``model`` (strict); returns the model."""
    check_state_dict(model, state_dict, source)
    model.load_state_dict(dict(state_dict), strict=True)
    return model
