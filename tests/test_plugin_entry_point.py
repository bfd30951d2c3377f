"""Third-party predictors found through the ``thomas_env.predictors`` entry-point group.

The plugin package in ``tests/data/plugin_pkg`` is installed with pip into a temporary
``--target`` folder (no network, no change to the venv); the folder is put on ``sys.path`` so
that :func:`importlib.metadata.entry_points` sees its ``.dist-info``.
"""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

import thomas_env
from thomas_env import predictor as registry_mod

PLUGIN = Path(__file__).resolve().parent / "data" / "plugin_pkg"
PLUGIN_ID = "plugin-stationary-v0"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    target = tmp_path_factory.mktemp("plugin_site")
    # build from a copy: setuptools writes build/ and *.egg-info next to the sources
    src = tmp_path_factory.mktemp("plugin_src") / "plugin_pkg"
    shutil.copytree(PLUGIN, src, ignore=shutil.ignore_patterns("build", "*.egg-info",
                                                               "__pycache__"))
    cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-index",
           "--no-build-isolation", "--disable-pip-version-check", "--target", str(target),
           str(src)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    if res.returncode != 0:
        pytest.fail(f"pip could not install the test plugin:\n{res.stdout}\n{res.stderr}")
    assert list(target.glob("thomas_plugin_demo-*.dist-info"))
    sys.path.insert(0, str(target))
    importlib.invalidate_caches()
    yield target
    sys.path.remove(str(target))
    importlib.invalidate_caches()
    registry_mod.registry.pop(PLUGIN_ID, None)
    sys.modules.pop("thomas_plugin_demo", None)
    registry_mod.refresh_entry_points()


def test_not_registered_without_the_plugin():
    # a fresh interpreter (this one may have the plugin on sys.path already)
    code = ("import thomas_env; from importlib import metadata; "
            f"assert {PLUGIN_ID!r} not in thomas_env.list_predictors(); "
            f"assert {PLUGIN_ID!r} not in [e.name for e in "
            "metadata.entry_points(group='thomas_env.predictors')]")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_entry_point_discovered_and_made(installed):
    eps = {ep.name: ep for ep in metadata.entry_points(group=registry_mod.ENTRY_POINT_GROUP)}
    assert PLUGIN_ID in eps and eps[PLUGIN_ID].value == "thomas_plugin_demo:StationaryPredictor"
    registry_mod.refresh_entry_points()
    assert PLUGIN_ID in thomas_env.list_predictors()
    p = thomas_env.make_predictor(PLUGIN_ID, jitter=0.5)
    assert isinstance(p, thomas_env.Predictor) and p.name == PLUGIN_ID
    assert type(p).__module__ == "thomas_plugin_demo"
    from thomas_env.datatypes import Snapshot
    from thomas_env.testing.synthetic import synthetic_scene

    snap = Snapshot.from_scene(synthetic_scene(num_agents=5, seed=0))
    pred = p.predict(snap)
    pred.validate(snap.num_agents, snap.future_steps)
    ok = snap.present
    assert np.allclose(pred.trajectories[0, ok, -1], snap.current_xy[ok] + [0.5, 0.0])


def test_plugin_passes_check_predictor(installed):
    checks = pytest.importorskip("thomas_env.testing")
    if not hasattr(checks, "check_predictor"):
        pytest.skip("thomas_env.testing.check_predictor not available")
    registry_mod.refresh_entry_points()
    checks.check_predictor(thomas_env.make_predictor(PLUGIN_ID))


def test_plugin_drives_the_env(installed):
    from thomas_env.testing.synthetic import synthetic_scene

    registry_mod.refresh_entry_points()
    env = thomas_env.parallel_env(scenes=[synthetic_scene(num_agents=5, seed=1)],
                                  predictor=PLUGIN_ID)
    obs, infos = env.reset(seed=0)
    info = next(iter(infos.values()))
    assert info["prediction"] is not None and info["metrics"]["minFDE"] > 0
