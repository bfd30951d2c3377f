"""``thomas-env`` command line (thin: parses, calls the library, prints).

Each command group lives in :mod:`thomas_env.commands` and registers itself on :data:`app`.
Errors of this package (:class:`~thomas_env.errors.ThomasEnvError`), and file-system errors
(``OSError``) and ``MemoryError``, are printed as one line on stderr with exit code 2; any other
exception is a bug and prints one line with exit code 1. ``--debug`` (anywhere on the command
line, or ``THOMAS_ENV_DEBUG=1``) shows the traceback instead.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import NoReturn

import typer

from thomas_env.errors import ThomasEnvError

app = typer.Typer(
    name="thomas-env",
    help="Evaluate joint multi-agent trajectory predictors on driving scenes.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # help texts carry units in brackets ("[steps]", "[m]"): not rich markup
    rich_markup_mode=None,
)

#: Command modules, each with ``register(app)``; order is the help order.
COMMAND_MODULES = (
    "thomas_env.commands.generate",
    "thomas_env.commands.data",
    "thomas_env.commands.list",
    "thomas_env.commands.score",
    "thomas_env.commands.predict",
    "thomas_env.commands.evaluate",
    "thomas_env.commands.seeds",
    "thomas_env.commands.preprocess",
    "thomas_env.commands.train",
    "thomas_env.commands.render",
    "thomas_env.commands.bench",
    "thomas_env.commands.study",
    "thomas_env.commands.simulate",
)

_state = {"debug": False}


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks for errors."),
) -> None:
    _state["debug"] = debug or bool(os.environ.get("THOMAS_ENV_DEBUG"))


def _register_all() -> None:
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue
            raise
        mod.register(app)


_register_all()


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns the exit code."""
    args = list(argv if argv is not None else sys.argv[1:])
    debug = "--debug" in args
    if debug:
        # --debug is the root's option, but the internal-error line tells the user to add it,
        # and they put it at the end: accept it anywhere
        args = ["--debug"] + [a for a in args if a != "--debug"]
    try:
        # without standalone mode, click hands back the code of typer.Exit(code) and of a
        # Ctrl-C (130, its KeyboardInterrupt turned into Exit) instead of raising them
        rv = app(args=args, standalone_mode=False)
        if isinstance(rv, int) and not isinstance(rv, bool) and rv:
            if rv == 130:
                print("interrupted", file=sys.stderr)
            return rv
    except ThomasEnvError as e:
        if debug or _state["debug"]:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2
    except typer.Exit as e:
        return int(e.exit_code or 0)
    except SystemExit as e:
        return int(e.code or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        # usage errors of the (possibly vendored) click inside typer: ClickException-like
        show = getattr(e, "show", None)
        if callable(show) and hasattr(e, "exit_code"):
            show()
            return int(e.exit_code or 2)
        if type(e).__name__ == "Abort":
            return 1
        if debug or _state["debug"]:
            raise
        if isinstance(e, OSError):  # a file system problem the typed checks did not foresee
            where = f"{e.filename}: " if getattr(e, "filename", None) else ""
            print(f"error: {where}{e.strerror or e}", file=sys.stderr)
            return 2
        if isinstance(e, MemoryError):
            print("error: out of memory", file=sys.stderr)
            return 2
        print(f"error: internal error, a bug in thomas-env ({type(e).__name__}: {e}); rerun "
              "with --debug for the traceback and report it", file=sys.stderr)
        return 1
    return 0


def entry() -> NoReturn:
    """The ``thomas-env`` program and ``python -m thomas_env``: :func:`main`, then exit with
    its code.

    A process that started a ``torch.distributed`` process group (``train`` under torchrun;
    :mod:`thomas_env.process`) leaves with :func:`os._exit` once its stdout and stderr are
    flushed, skipping the interpreter's teardown; any other exits normally (a pod that only
    sets ``WORLD_SIZE`` keeps its Ray shutdown and ``atexit`` handlers). In torch 2.13 a
    ``DistributedDataParallel`` model keeps its gloo process group alive after
    ``destroy_process_group()``: its store thread, transport thread and two worker threads
    were still running after it and a ``gc.collect()`` (measured here with two CPU
    processes; without DDP they stop). One CI run saw rank 1 of a finished two-process run
    abort in that teardown ("terminate called without an active exception", SIGABRT), so
    torchrun reported a failed run after training had ended and the checkpoint was written.
    Nothing is left to tear down there: checkpoints and logs are closed by the time
    :func:`main` returns.
    """
    from thomas_env.process import PROCESS_GROUP, started

    try:
        code = main()
    except BaseException:  # --debug re-raises: the traceback, then the same exit
        if not started(PROCESS_GROUP):
            raise
        import traceback

        traceback.print_exc()
        code = 1
    if started(PROCESS_GROUP):
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed or broken pipe: nothing more to write
                pass
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
