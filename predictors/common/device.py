"""The torch device and numeric precision, chosen once and passed down.

Every command that runs a model (``train``, ``evaluate``, ``benchmark``, ``bench thomas``) and
every learned predictor (``make_predictor("thomas-v0", device="cuda")``) takes a device spec
and a precision and resolves them here, so the rules are the same everywhere:

* ``"auto"``: CUDA when it is available, else the CPU. Under ``torchrun`` (``LOCAL_RANK`` set)
  CUDA means ``cuda:LOCAL_RANK``, one GPU per process.
* ``"cpu"``.
* ``"cuda"``: the current CUDA device (``cuda:LOCAL_RANK`` under ``torchrun``); ``"cuda:N"``:
  GPU ``N``. Without CUDA (a CPU-only torch, no driver, no GPU, ``N`` out of range) this is a
  :class:`~thomas_env.errors.ConfigError`: a run never falls back to the CPU silently.

Precision (:data:`PRECISIONS`):

* ``"32"``: float32 everywhere (the default; on the CPU results are bit-identical to runs
  that never heard of devices).
* ``"bf16-mixed"``: :func:`torch.autocast` with ``bfloat16`` (weights, optimizer state and the
  loss reduction stay float32; bfloat16 has float32's range, so no gradient scaler). Supported
  on CUDA devices that support bfloat16 (Ampere and newer) and, for checking, on the CPU
  (torch's CPU autocast; slower than float32 on most CPUs, which have no bfloat16 units).

Inference under ``bf16-mixed`` (:func:`autocast_networks`) runs each top-level network of a
model (its direct sub-modules: encoder, decoder, trajectory MLP, recombination) under autocast
and returns their floating outputs as float32: the glue between them (sampling, geometry, the
conversion of the outputs to numpy) stays float32.

The chosen device is printed on stderr (:func:`announce`) and reported as ``device`` in every
``--json`` of the commands above.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
from collections.abc import Iterator

import torch
from torch import nn

from thomas_env.errors import ConfigError

#: accepted ``--precision`` values
PRECISIONS = ("32", "bf16-mixed")
#: accepted ``--device`` forms (besides ``cuda:N``)
DEVICE_SPECS = ("auto", "cpu", "cuda")


def _local_rank() -> int | None:
    v = os.environ.get("LOCAL_RANK")
    if v is None:
        return None
    try:
        return int(v)
    except ValueError:
        raise ConfigError(f"environment variable LOCAL_RANK={v!r} is not an integer") from None


def cuda_problem() -> str | None:
    """Why CUDA cannot be used in this process (None when it can)."""
    if not torch.backends.cuda.is_built():
        return f"this torch ({torch.__version__}) is built without CUDA"
    if not torch.cuda.is_available():
        return "no CUDA device is visible (no GPU, no driver, or CUDA_VISIBLE_DEVICES empty)"
    return None


def resolve_device(spec: str | torch.device | None = "auto") -> torch.device:
    """The torch device for ``spec`` (see the module docstring).

    Args:
        spec: ``"auto"`` (also None), ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or a
            :class:`torch.device`.

    Raises:
        ConfigError: an unknown spec, or CUDA asked for where it cannot be used (the message
            says why and what to pass instead).
    """
    if isinstance(spec, torch.device):
        spec = str(spec)
    spec = "auto" if spec is None else str(spec).strip().lower()
    rank = _local_rank()
    if spec == "auto":
        if cuda_problem() is not None:
            return torch.device("cpu")
        spec = "cuda"
    if spec == "cpu":
        return torch.device("cpu")
    if spec == "cuda" or spec.startswith("cuda:"):
        index: int | None = None
        if spec.startswith("cuda:"):
            try:
                index = int(spec[5:])
            except ValueError:
                raise ConfigError(f"device {spec!r}: the GPU index must be an integer "
                                  "(cuda:0, cuda:1, ...)") from None
            if index < 0:
                raise ConfigError(f"device {spec!r}: the GPU index must be >= 0")
        why = cuda_problem()
        if why is not None:
            raise ConfigError(f"device {spec!r} asked for, but {why}; pass --device cpu "
                              "(device='cpu') to run on the CPU")
        count = torch.cuda.device_count()
        if index is None:
            index = rank if rank is not None else torch.cuda.current_device()
        if index >= count:
            raise ConfigError(f"device {spec!r}: GPU {index} does not exist ({count} visible"
                              f"{', LOCAL_RANK=' + str(rank) if rank is not None else ''})")
        return torch.device("cuda", index)
    raise ConfigError(f"device {spec!r}: choose one of auto, cpu, cuda, cuda:N")


def check_precision(precision: str | None, device: torch.device) -> str:
    """``precision`` checked for ``device`` (None means ``"32"``).

    Raises:
        ConfigError: an unknown precision, or bf16-mixed on a GPU without bfloat16.
    """
    p = "32" if precision is None else str(precision).strip().lower()
    if p in ("fp32", "32-true", "float32"):
        p = "32"
    if p not in PRECISIONS:
        raise ConfigError(f"precision {precision!r}: choose one of {', '.join(PRECISIONS)}")
    if p == "bf16-mixed" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise ConfigError(f"precision bf16-mixed: {torch.cuda.get_device_name(device)} has no "
                          "bfloat16 support (Ampere or newer needed); use --precision 32")
    return p


def autocast(device: torch.device, precision: str):
    """The autocast context of ``precision`` on ``device`` (a no-op for ``"32"``)."""
    if precision == "bf16-mixed":
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def to_float32(obj):
    """``obj`` with every floating tensor inside (tuples, lists, dicts, dataclasses) as
    float32; anything else unchanged."""
    if isinstance(obj, torch.Tensor):
        return obj.float() if obj.is_floating_point() and obj.dtype != torch.float32 else obj
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):  # namedtuple
        return type(obj)(*(to_float32(v) for v in obj))
    if isinstance(obj, list | tuple):
        return type(obj)(to_float32(v) for v in obj)
    if isinstance(obj, dict):
        return {k: to_float32(v) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        changes = {}
        for f in dataclasses.fields(obj):
            if not f.init:
                continue
            v = getattr(obj, f.name)
            w = to_float32(v)
            if w is not v:
                changes[f.name] = w
        return dataclasses.replace(obj, **changes) if changes else obj
    return obj


class _AutocastForward:
    """A module's ``forward`` run under autocast, floating outputs returned as float32."""

    def __init__(self, forward, device_type: str) -> None:
        self.forward = forward
        self.device_type = device_type

    def __call__(self, *args, **kwargs):
        with torch.autocast(device_type=self.device_type, dtype=torch.bfloat16):
            out = self.forward(*args, **kwargs)
        return to_float32(out)


@contextlib.contextmanager
def autocast_networks(model: nn.Module, device: torch.device, precision: str) -> Iterator[None]:
    """Run ``model``'s direct sub-modules under bfloat16 autocast while the context is open
    (``precision == "bf16-mixed"``; a no-op for ``"32"``). See the module docstring."""
    if precision != "bf16-mixed":
        yield
        return
    patched = []
    try:
        for child in model.children():
            if "forward" in child.__dict__:  # already wrapped (re-entrant call)
                continue
            child.forward = _AutocastForward(child.forward, device.type)
            patched.append(child)
        yield
    finally:
        for child in patched:
            del child.forward


def describe(device: torch.device) -> str:
    """``"cpu"`` or ``"cuda:0 (NVIDIA H100 80GB HBM3)"``."""
    if device.type == "cuda":
        return f"{device} ({torch.cuda.get_device_name(device)})"
    return str(device)


def announce(device: torch.device, precision: str, what: str = "") -> None:
    """Print the chosen device and precision on stderr (one line)."""
    lead = f"{what}: " if what else ""
    print(f"{lead}device {describe(device)}, precision {precision}", file=sys.stderr,
          flush=True)


def synchronize(device: torch.device) -> None:
    """Wait for the device's queued work (CUDA kernels run asynchronously); a no-op on CPU."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def model_device(model: nn.Module) -> torch.device:
    """The device of ``model``'s first parameter or buffer (the CPU for an empty model)."""
    for t in model.parameters():
        return t.device
    for t in model.buffers():
        return t.device
    return torch.device("cpu")


__all__ = [
    "DEVICE_SPECS",
    "PRECISIONS",
    "announce",
    "autocast",
    "autocast_networks",
    "check_precision",
    "cuda_problem",
    "describe",
    "model_device",
    "resolve_device",
    "synchronize",
    "to_float32",
]
