"""``thomas-env preprocess``: build a model's training features once, into a feature cache.

::

    thomas-env preprocess --data ROOT --split train --out CACHE [--predictor thomas-v0]
                          [--workers N] [--max-scenes N] [--force] [--json]

Reads the scenes of ``--data`` (an INTERACTION-layout root, a case or track file, a folder of
Argoverse 2 scenarios, or the bundled data when omitted) once and writes the frame-independent
part of every scene's training sample into sharded files under ``CACHE``
(:mod:`predictors.common.cache` documents the format). ``thomas-env train --cache CACHE``
then trains from it with a torch DataLoader; its samples are bit-identical to those built from
the scenes. The cache records a hash of the feature code and the model's feature config: a
cache built by other code or for another config is refused by ``train`` with both hashes.

``--workers N`` loads and encodes the files of the split in N processes (one task per case or
track file; the scene order is that of ``load_scenes``). Progress goes to stderr; ``--json``
prints the manifest (plus ``seconds``) on stdout.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from thomas_env.errors import ConfigError


def register(app: typer.Typer) -> None:
    @app.command("preprocess")
    def preprocess(
        data: str = typer.Option(None, "--data", help="Data root, file or AV2 folder "
                                 "(default: the bundled data)."),
        split: str = typer.Option("train", "--split", help="Split folder to cache."),
        out: Path = typer.Option(..., "--out", help="Cache folder to write."),
        predictor: str = typer.Option(
            "thomas-v0", "--predictor", "-p",
            help="Whose feature config to cache (a predictor with a trainer)."),
        workers: int = typer.Option(1, "--workers", help="Processes building the features."),
        max_scenes: int = typer.Option(None, "--max-scenes",
                                       help="Cache only the first this-many scenes."),
        force: bool = typer.Option(False, "--force", help="Replace an existing cache."),
        quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
        json_out: bool = typer.Option(False, "--json", help="Print the manifest on stdout."),
    ) -> None:
        """Build PREDICTOR's training features of --data once, for train --cache."""
        if workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {workers}")
        if max_scenes is not None and max_scenes < 1:
            raise ConfigError(f"--max-scenes must be >= 1, got {max_scenes}")
        from predictors.common.cache import build_cache
        from thomas_env.commands.train import cache_feature_config

        cfg = cache_feature_config(predictor)
        path = None if data in (None, "", "default") else data
        print(f"preprocessing {data or 'the bundled data'} ({split}) for {predictor} into "
              f"{out} with {workers} worker(s)", file=sys.stderr, flush=True)
        manifest = build_cache(path, out, cfg, split=split, workers=workers,
                               predictor=predictor, max_scenes=max_scenes, force=force,
                               progress=not quiet)
        if json_out:
            typer.echo(json.dumps(manifest))
        else:
            mb = manifest["bytes"] / 2**20
            typer.echo(f"{manifest['scenes']} scenes, {len(manifest['shards'])} shards, "
                       f"{manifest['lane_graphs']} lane graphs, {mb:.1f} MiB in "
                       f"{manifest['seconds']:.1f} s -> {out} "
                       f"(feature hash {manifest['feature_hash']})")
