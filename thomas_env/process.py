"""What this process started that its exit has to respect, noted where it starts.

:func:`thomas_env.cli.entry` reads it: a process that started a ``torch.distributed`` process
group (``thomas-env train`` under torchrun, :mod:`predictors.common.training`) leaves with
``os._exit`` after its output is flushed, skipping the interpreter's teardown (see ``entry``);
any other process exits normally, so that Ray, multiprocessing and ``atexit`` clean up.
"""

from __future__ import annotations

#: a torch.distributed process group was created by this process (and destroyed again)
PROCESS_GROUP = "process-group"

_STARTED: set[str] = set()


def note_started(what: str) -> None:
    """Record that this process started ``what`` (e.g. :data:`PROCESS_GROUP`)."""
    _STARTED.add(what)


def started(what: str) -> bool:
    """Whether this process started ``what``."""
    return what in _STARTED


__all__ = ["PROCESS_GROUP", "note_started", "started"]
