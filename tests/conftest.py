"""Shared fixtures. The real-data fixtures live in ``tests/data/`` (see its README for sources and
licences), so a fresh clone runs every test without anything beside it."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TEST_DATA = Path(__file__).resolve().parent / "data"
AV2_SCENARIO = TEST_DATA / "av2" / "forecasting_scenarios" / "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
INTERACTION_TRACKS = TEST_DATA / "interaction" / "tracks" / "TestScenarioForScripts_vehicle_tracks_000.csv"
INTERACTION_MAP = TEST_DATA / "interaction" / "maps" / "TestScenarioForScripts.osm"


def need(path: Path) -> Path:
    """Return ``path``; a missing fixture is a broken checkout, so the test fails (never skips)."""
    assert path.exists(), f"test fixture {path} is missing from tests/data/"
    return path


@pytest.fixture
def av2_scenario_dir() -> Path:
    return need(AV2_SCENARIO)


@pytest.fixture
def interaction_tracks() -> Path:
    return need(INTERACTION_TRACKS)


@pytest.fixture
def interaction_map() -> Path:
    return need(INTERACTION_MAP)


@pytest.fixture
def scene():
    from thomas_env.testing.synthetic import synthetic_scene

    return synthetic_scene(num_agents=8, seed=0)


@pytest.fixture(params=["synthetic", "bundled"])
def kind(request):
    """Env tests run on synthetic scenes and on the bundled default data (skipped if absent)."""
    if request.param == "bundled":
        from envkit import bundled_or_skip

        bundled_or_skip()
    return request.param


@pytest.fixture
def one_torch_thread():
    """One torch thread for the test, restored afterwards: on a shared 2-core machine two OpenMP
    threads stall whenever another process takes a core (tests run up to 10x slower). Test
    modules that run models use it with ``pytestmark = pytest.mark.usefixtures(...)``."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
