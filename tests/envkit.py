"""Scene helpers shared by the env test modules (imported by them and by ``conftest.py``)."""

from __future__ import annotations

import pytest

from thomas_env.testing.synthetic import synthetic_scene


def synthetic(n=3, **kw):
    """``n`` seeded synthetic scenes (10 agents, one pedestrian each by default)."""
    kw.setdefault("num_agents", 10)
    return [synthetic_scene(seed=s, with_pedestrian=True, **kw) for s in range(n)]


def bundled_or_skip():
    """The bundled default val scenes, or skip the test with the reason."""
    from thomas_env.data import load_scenes
    from thomas_env.errors import DataError

    try:
        return load_scenes(None, split="val")
    except DataError as e:
        pytest.skip(f"bundled default data not available: {e}")
