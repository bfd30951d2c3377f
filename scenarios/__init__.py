"""Scenario ids, the highway-env scene generator and the bundled default scenes.

This module is lightweight: it does not import highway-env (the generator,
:mod:`scenarios.highway`, does, and is imported on first use).

* :data:`SCENARIOS` maps each scenario id to its :class:`~scenarios.config.ScenarioConfig`
  (see :mod:`scenarios.config` for what each one simulates); :func:`list_scenarios` lists them.
* :func:`generate_scenes` generates seeded cases of one scenario
  (:func:`scenarios.highway.generate_scenes`).
* :func:`default_data_dir` is the bundled default data, laid out like an INTERACTION v1.2
  download: ``maps/<scenario>.osm``, ``train/<scenario>_train.csv.gz``,
  ``val/<scenario>_val.csv.gz`` (gzip-compressed INTERACTION case files: the plain CSVs would
  be about six times larger). :data:`DEFAULT_DATA` says how each file is generated;
  ``thomas-env generate --default`` regenerates all of it byte for byte.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from scenarios.config import (
    SCENARIOS,
    Crossing,
    Geometry,
    Realism,
    ScenarioConfig,
    SpawnLane,
    get_scenario,
    map_variant,
    scenario_config,
    variant_name,
)

#: Scenario types of the bundled default data.
DEFAULT_SCENARIOS = ("highway-v0", "merge-v0", "roundabout-v0", "intersection-v0")


@dataclass(frozen=True)
class SplitSpec:
    """One case file of a data set: ``<split>/<name>_<split>.csv.gz``.

    Attributes:
        scenario: scenario id.
        split: ``train`` or ``val``.
        cases: number of cases.
        seed: generator seed (train and val seeds differ, so their episodes are disjoint).
        variant: 0 for the scenario's own map, ``n >= 1`` for its randomised map ``n``
            (:func:`scenarios.config.map_variant`; the file is then
            ``<split>/<scenario>-map<n>_<split>.csv.gz`` with ``maps/<scenario>-map<n>.osm``).
    """

    scenario: str
    split: str
    cases: int
    seed: int
    variant: int = 0

    @property
    def name(self) -> str:
        """File and map name: the scenario id, or ``<scenario>-map<variant>`` for a randomised
        map (:func:`scenarios.config.map_variant`)."""
        return self.scenario if self.variant == 0 else variant_name(self.scenario, self.variant)

    @property
    def relpath(self) -> str:
        """Path of the file inside the data folder."""
        return f"{self.split}/{self.name}_{self.split}.csv.gz"


#: Train cases per scenario type in the bundled data.
DEFAULT_TRAIN_CASES = 1500
#: Validation cases per scenario type in the bundled data.
DEFAULT_VAL_CASES = 150

#: The bundled default data: train seeds 11, 21, 31, 41 and validation seeds 12, 22, 32, 42.
DEFAULT_DATA: tuple[SplitSpec, ...] = tuple(
    SplitSpec(sid, split, n, 10 * (k + 1) + (1 if split == "train" else 2))
    for k, sid in enumerate(DEFAULT_SCENARIOS)
    for split, n in (("train", DEFAULT_TRAIN_CASES), ("val", DEFAULT_VAL_CASES))
)


#: Randomised maps of each scenario type in the realistic data set's train split (variants
#: 1..10, :data:`REALISTIC_TRAIN_CASES` cases each) and val split (11..13, other layouts).
REALISTIC_TRAIN_MAPS = tuple(range(1, 11))
REALISTIC_VAL_MAPS = (11, 12, 13)
REALISTIC_TRAIN_CASES = DEFAULT_TRAIN_CASES // len(REALISTIC_TRAIN_MAPS)
REALISTIC_VAL_CASES = DEFAULT_VAL_CASES // len(REALISTIC_VAL_MAPS)

#: The realistic data set (:class:`~scenarios.config.Realism` traffic on
#: :class:`~scenarios.config.Geometry` maps), generated on demand with
#: ``thomas-env generate --realistic --out DIR``: the case counts of :data:`DEFAULT_DATA` per
#: scenario type and split, spread over 10 train maps and 3 other val maps per type; map ``v``
#: of type ``k`` (0..3) has seed ``100 v + 10 (k + 1) + 3`` (train) or ``... + 4`` (val).
REALISTIC_DATA: tuple[SplitSpec, ...] = tuple(
    SplitSpec(sid, split, n, 100 * v + 10 * (k + 1) + (3 if split == "train" else 4), v)
    for k, sid in enumerate(DEFAULT_SCENARIOS)
    for split, n, maps in (("train", REALISTIC_TRAIN_CASES, REALISTIC_TRAIN_MAPS),
                           ("val", REALISTIC_VAL_CASES, REALISTIC_VAL_MAPS))
    for v in maps
)


def default_data_dir() -> Path:
    """The bundled default data folder (``maps/``, ``train/``, ``val/``), inside the package."""
    return Path(__file__).resolve().parent / "data"


def real_check_dir() -> Path:
    """The real Argoverse 2 scenario shipped with the package (``real/av2``, kept out of the
    bundled default data folder so that it never mixes with the generated splits; CC BY-NC-SA
    4.0, non-commercial use only: see the ``LICENSE.md`` beside it)."""
    return Path(__file__).resolve().parent / "real" / "av2"


def list_scenarios() -> list[str]:
    """Scenario ids, in :data:`SCENARIOS` order."""
    return list(SCENARIOS)


def generate_scenes(scenario_id: str, num_cases: int, seed: int, **kwargs):
    """Generate seeded cases of a scenario; see :func:`scenarios.highway.generate_scenes`."""
    from scenarios.highway import generate_scenes as _generate

    return _generate(scenario_id, num_cases, seed, **kwargs)


__all__ = [
    "DEFAULT_DATA",
    "DEFAULT_SCENARIOS",
    "DEFAULT_TRAIN_CASES",
    "DEFAULT_VAL_CASES",
    "REALISTIC_DATA",
    "REALISTIC_TRAIN_MAPS",
    "REALISTIC_VAL_MAPS",
    "SCENARIOS",
    "Crossing",
    "Geometry",
    "Realism",
    "ScenarioConfig",
    "SpawnLane",
    "SplitSpec",
    "default_data_dir",
    "generate_scenes",
    "get_scenario",
    "list_scenarios",
    "map_variant",
    "scenario_config",
]
