"""``thomas-env bench NAME``: speed benchmarks, each printing both sides of a comparison.

Every benchmark module exposes ``run(quick: bool = False, ...) -> dict`` (figures, including
the reference measured in the same run and the ratio) and ``format_result(result) -> str``
(a human-readable table). Benchmarks never run in the test suite as timed assertions.

Those that run a model (``thomas``, ``train``, ``gpu``) also take ``device=`` and
``precision=`` (``--device auto|cpu|cuda|cuda:N``, ``--precision 32|bf16-mixed``; the chosen
device is printed on stderr and is the key ``device`` of ``--json``); ``train`` takes
``data=`` (``--data``: a second, larger data root or feature cache whose training memory is
compared with the bundled split's). Giving ``--device`` or ``--data`` to a benchmark that does
not take it is an error, not a silent no-op.
"""

from __future__ import annotations

import importlib
import inspect
import json

import typer

from thomas_env.commands.options import device_option, precision_option, resolve_device_option
from thomas_env.errors import ConfigError

#: bench name -> module implementing ``run`` and ``format_result``.
BENCHES = {
    "data": "thomas_env.bench.data",
    "metrics": "thomas_env.bench.metrics",
    "env": "thomas_env.bench.env",
    "loop": "thomas_env.bench.loop",
    "thomas": "predictors.thomas.bench",
    "train": "predictors.common.bench_train",
    "gpu": "predictors.common.bench_gpu",
}


def bench_kwargs(name: str, run, *, quick: bool, device: str | None, precision: str | None,
                 data: str | None) -> dict:
    """The keyword arguments of benchmark ``name``'s ``run`` for the given options: only those
    its signature takes (``--device`` defaults to ``auto`` where it does, resolved to the
    device used); an option it does not take is a :class:`ConfigError`."""
    params = inspect.signature(run).parameters
    kwargs: dict = {"quick": quick}
    given = {"device": device, "precision": precision, "data": data}
    for key, value in given.items():
        if key in params:
            if key == "device" and value is None:
                value = "auto"
            if value is not None:
                kwargs[key] = value
        elif value is not None:
            raise ConfigError(f"bench {name} does not take --{key}")
    if "device" in kwargs:
        dev, prec = resolve_device_option(kwargs["device"], kwargs.get("precision"),
                                          f"bench {name}")
        kwargs["device"] = dev
        if "precision" in params:  # a bench without --precision runs in float32
            kwargs["precision"] = prec
    return kwargs


def register(app: typer.Typer) -> None:
    @app.command("bench")
    def bench(
        name: str = typer.Argument(..., help=f"One of: {', '.join(BENCHES)}."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
        quick: bool = typer.Option(False, "--quick", help="Smaller sizes (smoke run)."),
        device: str = device_option(None, what="loop, thomas, train and gpu (default auto)"),
        precision: str = precision_option(None),
        data: str = typer.Option(
            None, "--data", help="For train: a larger data root or feature cache to compare "
            "training memory with the bundled split's."),
    ) -> None:
        """Speed benchmark NAME; prints both sides of each comparison and their ratio."""
        if name not in BENCHES:
            raise ConfigError(f"unknown benchmark {name!r}; choose one of {', '.join(BENCHES)}")
        mod = importlib.import_module(BENCHES[name])
        kwargs = bench_kwargs(name, mod.run, quick=quick, device=device, precision=precision,
                              data=data)
        result = mod.run(**kwargs)
        if json_out:
            typer.echo(json.dumps(result, indent=None, sort_keys=False))
        else:
            typer.echo(mod.format_result(result))
