"""Resumable runs: finished cases are appended to JSON-lines files as they finish.

A run with an output folder keeps, under ``<out>/run/``:

* ``manifest.json``: everything that decides the numbers (the :class:`EvaluationConfig`, the
  predictor names in order, a hash of the case ids in order), plus ``complete`` once the run
  has finished;
* one ``<n>-<predictor>.jsonl`` per predictor, one line per finished case, appended (and
  flushed to disk) as each batch of cases finishes:
  ``{"case": id, "values": {metric: value}, "valid": {metric: bool}, "notes": {...},
  "ms": ms, "num_modes": L, "num_agents": A, "num_targets": N, "num_unforecast": U}``
  (``num_unforecast`` is absent from the records of older run folders).

A run killed at any point (even with SIGKILL) loses at most the batches in flight: with
``resume=True`` the cases already on disk are read back (JSON floats round-trip exactly) and
only the others are computed, and the final numbers equal those of an uninterrupted run
(per-case values do not depend on batching). A manifest of another configuration is refused;
so is an unfinished run when ``resume`` is not asked for (unless ``force``), so that nothing is
thrown away by accident. A finished run is simply replaced by a new one.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from thomas_env.errors import ConfigError

RUN_FOLDER = "run"
MANIFEST = "manifest.json"
FORMAT_VERSION = 1


def cases_hash(case_ids) -> str:
    """A short hash of the case ids, in order."""
    h = hashlib.sha256()
    for c in case_ids:
        h.update(str(c).encode("utf-8") + b"\0")
    return h.hexdigest()[:16]


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name)[:80]


def _json_value(v: float):
    v = float(v)
    return v if math.isfinite(v) else None  # NaN/inf only appear where a case is invalid


@dataclass
class CaseStore:
    """The run folder of a resumable evaluation (see the module docstring).

    Args:
        out: the output folder (``<out>/run/`` is created).
        manifest: the run's configuration (JSON-able).
        predictors: predictor names, in order.
        resume: continue an unfinished run with the same manifest.
        force: start over even if an unfinished run is there.
    """

    out: Path
    manifest: dict
    predictors: list[str]
    resume: bool = False
    force: bool = False
    done: list[dict] = field(default_factory=list)  # per predictor: case id -> record

    def __post_init__(self) -> None:
        self.folder = Path(self.out) / RUN_FOLDER
        self.manifest = {"format": FORMAT_VERSION, **self.manifest,
                         "predictors": list(self.predictors)}
        path = self.folder / MANIFEST
        old = None
        if path.is_file():
            try:
                old = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError) as e:
                raise ConfigError(f"{path}: unreadable run manifest ({e}); delete the "
                                  f"folder {self.folder} to start over") from None
        self.done = [{} for _ in self.predictors]
        if self.resume:
            if old is None:
                raise ConfigError(f"--resume: no run to resume in {self.out} (no {RUN_FOLDER}/"
                                  f"{MANIFEST})")
            mine = {k: v for k, v in self.manifest.items()}
            theirs = {k: v for k, v in old.items() if k != "complete"}
            if mine != theirs:
                diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
                raise ConfigError(f"--resume: the run in {self.out} has another configuration "
                                  f"(differs in: {', '.join(diff)}); use another --out, or "
                                  "drop --resume to start over")
            for i in range(len(self.predictors)):
                self.done[i] = self._read(i)
        else:
            if old is not None and not old.get("complete") and not self.force:
                raise ConfigError(f"{self.out} holds an unfinished run: --resume continues it, "
                                  "--force starts over")
            self.folder.mkdir(parents=True, exist_ok=True)
            mine = {self._file(i).name for i in range(len(self.predictors))}
            for f in self.folder.glob("*.jsonl"):
                if f.name not in mine:  # another run's predictors: not part of this run
                    f.unlink()
            for i in range(len(self.predictors)):
                self._file(i).write_text("", encoding="utf-8")
            self._write_manifest(complete=False)

    # -- files --------------------------------------------------------------------------

    def _file(self, i: int) -> Path:
        return self.folder / f"{i}-{_safe(self.predictors[i])}.jsonl"

    def _write_manifest(self, complete: bool) -> None:
        tmp = self.folder / (MANIFEST + ".tmp")
        tmp.write_text(json.dumps({**self.manifest, "complete": complete}, indent=1),
                       encoding="utf-8")
        os.replace(tmp, self.folder / MANIFEST)

    def _read(self, i: int) -> dict:
        path = self._file(i)
        out: dict = {}
        if not path.is_file():
            return out
        good = 0  # bytes of the whole lines read
        with open(path, "rb") as f:
            for line in f:
                try:
                    if not line.endswith(b"\n"):
                        raise ValueError("no end of line")
                    rec = json.loads(line)
                except ValueError:
                    break  # a line cut by the kill: the batch it belongs to is recomputed
                out[rec["case"]] = rec
                good += len(line)
        if good < path.stat().st_size:
            # cut the torn tail, so that the records appended next start on a line of their own
            with open(path, "r+b") as f:
                f.truncate(good)
        return out

    # -- API ----------------------------------------------------------------------------

    def finished(self, i: int) -> dict:
        """case id -> record of the cases of predictor ``i`` already on disk."""
        return self.done[i]

    def append(self, i: int, case_ids, chunk) -> None:
        """Append predictor ``i``'s scores of ``case_ids`` (a :class:`ChunkScores`)."""
        lines = []
        for j, cid in enumerate(case_ids):
            if cid in self.done[i]:
                continue
            rec = {
                "case": cid,
                "values": {n: _json_value(v.value[j]) for n, v in chunk.values.items()},
                "valid": {n: bool(v.valid[j]) for n, v in chunk.values.items()},
                "notes": {n: v.note for n, v in chunk.values.items() if v.note},
                "ms": float(chunk.ms[j]),
                "num_modes": int(chunk.num_modes),
                "num_agents": int(chunk.num_agents[j]),
                "num_targets": int(chunk.num_targets[j]),
            }
            if chunk.num_unforecast is not None:
                rec["num_unforecast"] = int(chunk.num_unforecast[j])
            self.done[i][cid] = rec
            lines.append(json.dumps(rec, allow_nan=False))
        if lines:
            with open(self._file(i), "a", encoding="utf-8") as f:
                f.write("\n".join(lines) + "\n")
                f.flush()
                os.fsync(f.fileno())

    def chunk_from_records(self, i: int, case_ids):
        """The :class:`ChunkScores` of ``case_ids``, all finished, read back from disk."""
        from thomas_env.evaluation.results import ChunkScores
        from thomas_env.metrics import MetricValue

        recs = [self.done[i][c] for c in case_ids]
        names = list(recs[0]["values"])
        values = {
            n: MetricValue(
                value=np.asarray([0.0 if r["values"][n] is None else r["values"][n]
                                  for r in recs], dtype=np.float64),
                valid=np.asarray([r["valid"][n] for r in recs], dtype=bool),
                note=recs[-1]["notes"].get(n, ""),
            )
            for n in names
        }
        return ChunkScores(
            values=values,
            ms=np.asarray([r["ms"] for r in recs], dtype=np.float64),
            num_modes=max(r["num_modes"] for r in recs),
            num_agents=np.asarray([r["num_agents"] for r in recs], dtype=np.int64),
            num_targets=np.asarray([r["num_targets"] for r in recs], dtype=np.int64),
            # absent from the records of run folders written before it was recorded
            num_unforecast=(np.asarray([r["num_unforecast"] for r in recs], dtype=np.int64)
                            if all("num_unforecast" in r for r in recs) else None),
        )

    def complete(self) -> None:
        """Mark the run finished (a later run without ``resume`` may replace it)."""
        self._write_manifest(complete=True)


__all__ = ["CaseStore", "cases_hash"]
