""":class:`LoadReport`: what a reader read, loaded and skipped (nothing is dropped silently).

Every reader in :mod:`thomas_env.data` takes an optional ``report`` and adds its own figures to
it in place: the files it opened, the cases and agents it built, the rows it read from the files
and the rows that ended up in scenes, the lanelets of the maps it parsed, each skipped primitive
(a lanelet that cannot be built, a bad track in ``lenient`` mode) and warnings.
``thomas-env inspect`` prints it; ``--json`` prints :meth:`LoadReport.to_dict`.

Conventions (the row figures obey ``rows_read == rows_loaded + rows_dropped`` for every reader):

* ``rows_read``: data rows of the CSV / parquet files (header and blank lines excluded,
  malformed rows included).
* ``rows_loaded``: distinct file rows that ended up in at least one scene. A recorded track file
  cut into overlapping windows puts one row into several scenes; it still counts once.
* ``rows_dropped``: rows read that are in no scene, counted by the readers where they leave a
  row out (so the identity above checks their bookkeeping): malformed rows and rows of skipped
  lines, tracks and cases (``lenient``, each listed in ``skipped``), rows of the cases not
  built because of ``max_cases``, and, for recorded track files, rows of kept tracks that fall
  in no window (the agent is not valid at that window's last history frame, the frames after
  the last full window, windows not cut because of ``max_cases``). AV2 scenarios drop no row
  (every bad row raises).
* ``agents``: agents summed over scenes (an agent present in two cut windows counts twice), as are
  ``agents_by_type``.
* ``lanelets``: lanelets of each map parsed (a map shared by many cases counts once).
* ``lanelets_chained``: of those, the lanelets with a left or right bound made of several ways
  joined end to end (listed in ``chained``, see :func:`~thomas_env.data.osm.read_osm`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class LoadReport:
    """Mutable load statistics, filled in place by the readers.

    Attributes:
        format: ``interaction``, ``interaction-tracks``, ``av2``, ``lanelet2`` (a map alone), or
            ``mixed`` after merging reports of different formats.
        files: every file read (track/case/scenario files and maps), in read order.
        scenarios: scenario names, each once, in read order.
        cases: number of scenes built.
        agents: agents summed over scenes.
        agents_by_type: agents per type summed over scenes.
        rows_read: data rows read from the files.
        rows_loaded: distinct file rows that ended up in a scene.
        rows_dropped: rows read that are in no scene (see the module docstring).
        lanelets: lanelets loaded from the maps parsed.
        lanelets_chained: how many of them have a bound chained from several ways.
        chained: one dict per such lanelet: ``{"element": "relation 20", "file": path,
            "left": {"ways": [101, 102], "bound_id": 9001}}`` with a ``left`` and/or
            ``right`` entry for each chained side: its way ids in the driving direction and
            the synthetic bound id the lane graph gives it (``LaneGraph.left_bound_ids`` /
            ``right_bound_ids``).
        skipped: one dict per skipped primitive: ``{"element": "relation 123" | "track 5" |
            "case 3 track 5" | "line 17", "file": path, "reason": text}`` (plus ``row`` /
            ``field`` where known).
        warnings: human-readable warnings (one line each).
        maps: map files parsed.
        missing_maps: scenarios whose map was looked for and not found (their scenes have an
            empty lane graph; also in ``warnings``), each once.
    """

    format: str = ""
    files: list[str] = field(default_factory=list)
    scenarios: list[str] = field(default_factory=list)
    cases: int = 0
    agents: int = 0
    agents_by_type: dict[str, int] = field(default_factory=dict)
    rows_read: int = 0
    rows_loaded: int = 0
    rows_dropped: int = 0
    lanelets: int = 0
    lanelets_chained: int = 0
    chained: list[dict] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    maps: list[str] = field(default_factory=list)
    missing_maps: list[str] = field(default_factory=list)

    # -- filling -------------------------------------------------------------------------

    def set_format(self, fmt: str) -> None:
        """Record the format; a second, different one makes it ``mixed``."""
        if not self.format:
            self.format = fmt
        elif self.format != fmt:
            self.format = "mixed"

    def add_file(self, path: object) -> None:
        p = str(path)
        if p not in self.files:
            self.files.append(p)

    def add_scenario(self, name: str) -> None:
        if name and name not in self.scenarios:
            self.scenarios.append(name)

    def add_scenes(self, scenes: Iterable) -> None:
        """Count cases, agents and agents per type (and scenario names) of ``scenes``."""
        for s in scenes:
            self.cases += 1
            self.agents += s.num_agents
            for t in s.agents.types.tolist():
                self.agents_by_type[t] = self.agents_by_type.get(t, 0) + 1
            self.add_scenario(s.source.scenario)

    def skip(self, element: str, file: object, reason: str, **extra: object) -> None:
        """Record one skipped primitive (``element`` like ``"relation 12"``)."""
        entry = {"element": element, "file": str(file), "reason": reason}
        entry.update({k: v for k, v in extra.items() if v is not None})
        self.skipped.append(entry)

    def warn(self, message: str) -> None:
        self.warnings.append(message)

    def merge(self, other: LoadReport) -> LoadReport:
        """Add ``other``'s figures to this report (in place); returns ``self``."""
        if other.format:
            self.set_format(other.format)
        for f in other.files:
            self.add_file(f)
        for s in other.scenarios:
            self.add_scenario(s)
        for m in other.maps:
            if m not in self.maps:
                self.maps.append(m)
        self.cases += other.cases
        self.agents += other.agents
        for k, v in other.agents_by_type.items():
            self.agents_by_type[k] = self.agents_by_type.get(k, 0) + v
        self.rows_read += other.rows_read
        self.rows_loaded += other.rows_loaded
        self.rows_dropped += other.rows_dropped
        self.lanelets += other.lanelets
        self.lanelets_chained += other.lanelets_chained
        self.chained.extend(other.chained)
        self.skipped.extend(other.skipped)
        self.warnings.extend(other.warnings)
        for m in other.missing_maps:
            if m not in self.missing_maps:
                self.missing_maps.append(m)
        return self

    def missing_map_note(self) -> str | None:
        """:func:`missing_map_note` of :attr:`missing_maps`."""
        return missing_map_note(self.missing_maps)

    def skipped_note(self, shown: int = 3) -> str | None:
        """One line on what a lenient load skipped (None: nothing): the count and the first
        ``shown`` entries (``thomas-env inspect --lenient PATH`` lists them all)."""
        if not self.skipped:
            return None
        first = "; ".join(f"{e['element']} of {Path(e['file']).name}: {e['reason']}"
                          for e in self.skipped[:shown])
        more = f"; and {len(self.skipped) - shown} more" if len(self.skipped) > shown else ""
        return (f"--lenient: skipped {len(self.skipped)} bad track(s) / map element(s): "
                f"{first}{more} (thomas-env inspect --lenient lists them all)")

    # -- output --------------------------------------------------------------------------

    def to_dict(self) -> dict:
        """JSON-ready dict (``thomas-env inspect --json``)."""
        return {
            "format": self.format,
            "files": list(self.files),
            "maps": list(self.maps),
            "scenarios": list(self.scenarios),
            "cases": int(self.cases),
            "agents": int(self.agents),
            "agents_by_type": {k: int(v) for k, v in sorted(self.agents_by_type.items())},
            "rows_read": int(self.rows_read),
            "rows_loaded": int(self.rows_loaded),
            "rows_dropped": int(self.rows_dropped),
            "lanelets": int(self.lanelets),
            "lanelets_chained": int(self.lanelets_chained),
            "chained": [dict(c) for c in self.chained],
            "skipped": [dict(s) for s in self.skipped],
            "warnings": list(self.warnings),
            "missing_maps": list(self.missing_maps),
        }


def missing_map_note(scenarios: list[str]) -> str | None:
    """One line for the commands that load scenes to evaluate, train on or draw: which
    ``scenarios`` had no map (None when none is missing)."""
    if not scenarios:
        return None
    names = ", ".join(scenarios[:5])
    more = f" and {len(scenarios) - 5} more" if len(scenarios) > 5 else ""
    return (f"warning: no map for scenario(s) {names}{more} (looked for maps/<scenario>.osm "
            "or .osm_xy beside the files): their scenes have an empty lane graph, which "
            "changes every prediction that reads the map")
