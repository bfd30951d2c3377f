"""Command-line options shared by several commands (one definition, one help text)."""

from __future__ import annotations

import typer


def device_option(default: str | None = "auto", what: str = "the learned predictors"):
    """``--device auto|cpu|cuda|cuda:N`` (:mod:`predictors.common.device` resolves it)."""
    return typer.Option(
        default, "--device",
        help=f"Torch device of {what}: auto (CUDA when available, else the CPU), cpu, cuda "
             "or cuda:N (under torchrun, cuda is cuda:LOCAL_RANK).")


def lenient_option():
    """``--lenient``: skip bad tracks and map elements (reported) instead of stopping."""
    return typer.Option(
        False, "--lenient",
        help="Skip bad tracks / map primitives (counted on stderr; inspect --lenient lists "
             "them) instead of stopping at the first.")


def precision_option(default: str | None = "32"):
    """``--precision 32|bf16-mixed``."""
    return typer.Option(default, "--precision",
                        help="32 or bf16-mixed (bfloat16 autocast; GPUs of Ampere or newer).")


def resolve_device_option(device: str, precision: str, what: str) -> tuple[str, str]:
    """``--device`` / ``--precision`` resolved (:mod:`predictors.common.device`) and announced
    on stderr; returns the device as a string (``"cpu"``, ``"cuda:0"``) and the precision."""
    from predictors.common.device import announce, check_precision, resolve_device

    dev = resolve_device(device)
    prec = check_precision(precision, dev)
    announce(dev, prec, what)
    return str(dev), prec
