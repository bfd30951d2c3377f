"""The one predictor registry and its metadata: ``thomas-env list``, trainers, paper tables.

Entry-point plugins are simulated as in ``test_plugin_entry_point.py``: a folder holding a
package and its ``.dist-info`` is put on ``sys.path``, so that
:func:`importlib.metadata.entry_points` finds it. The ``.dist-info`` is written here directly
(what ``pip install --target`` leaves, without the build) so that it can also declare a
``thomas_env.trainers`` entry point.
"""

from __future__ import annotations

import ast
import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

import thomas_env
from thomas_env import predictor as registry_mod
from thomas_env.cli import main
from thomas_env.commands.train import TRAINERS, get_trainer, register_trainer
from thomas_env.errors import ConfigError
from thomas_env.evaluation import paper

REPO = Path(__file__).resolve().parents[1]
PLUGIN_ID = "registry-demo-stay-v0"

#: the built-in ids (the README's table of built-ins, plus thomas-conditional-v0)
BUILTIN_IDS = {
    "constant-velocity-v0", "kinematic-ctra-v0", "thomas-v0", "thomas-marginal-v0",
    "thomas-collision-aware-v0", "thomas-conditional-v0", "ilvm-v0", "scene-transformer-v0",
    "scalar-marginal-v0", "scalar-joint-v0", "heatmap-learned-marginal-v0",
    "heatmap-learned-joint-v0", "thomas-occupancy-aware-v0", "thomas-realistic-v0",
    "ilvm-realistic-v0", "scene-transformer-realistic-v0", "thomas-realistic-v1",
}
#: the ids ``thomas-env train`` trained before the registry carried trainers
TRAINABLE = {
    "thomas-v0": "predictors.thomas.train:train",
    "thomas-marginal-v0": "predictors.thomas.train:train",
    "thomas-realistic-v0": "predictors.thomas.train:train",
    "ilvm-realistic-v0": "predictors.ilvm.train:train",
    "scene-transformer-realistic-v0": "predictors.scene_transformer.train:train",
    "thomas-realistic-v1": "predictors.thomas.train:train",
    "thomas-conditional-v0": "predictors.thomas.conditional_train:train",
    "ilvm-v0": "predictors.ilvm.train:train",
    "scene-transformer-v0": "predictors.scene_transformer.train:train",
    "scalar-marginal-v0": "predictors.ablations.train:train_scalar_marginal",
    "scalar-joint-v0": "predictors.ablations.train:train_scalar_joint",
    "heatmap-learned-marginal-v0": "predictors.ablations.train:train_learned_marginal",
    "heatmap-learned-joint-v0": "predictors.ablations.train:train_learned_joint",
}


def _list_json(capsys) -> list[dict]:
    capsys.readouterr()
    assert main(["list", "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_list_json_has_every_builtin_with_its_metadata(capsys):
    rows = {r["id"]: r for r in _list_json(capsys)}
    assert set(registry_mod.BUILTINS) == BUILTIN_IDS
    assert BUILTIN_IDS <= set(rows)
    for pid in BUILTIN_IDS:
        r = rows[pid]
        spec = registry_mod.BUILTINS[pid]
        assert {"id", "description", "trainer", "tables", "checkpoint", "builtin"} <= set(r)
        assert r["builtin"] is True and r["source"] == "builtin" and r["description"]
        assert r["entry_point"] == spec.entry_point
        assert r["trainer"] == TRAINABLE.get(pid)
        assert r["tables"] == list(spec.tables)
        if r["checkpoint"] is not None:
            assert (REPO / r["checkpoint"]).is_file(), r["checkpoint"]
    assert rows["thomas-v0"]["tables"] == ["table1", "table2"]
    assert rows["constant-velocity-v0"]["checkpoint"] is None
    assert rows["thomas-collision-aware-v0"]["trainer"] is None
    assert rows["thomas-collision-aware-v0"]["checkpoint"] == rows["thomas-v0"]["checkpoint"]


def test_list_text_names_every_builtin(capsys):
    capsys.readouterr()
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for pid in BUILTIN_IDS:
        assert f"{pid} (built-in)" in out
    assert "predictors.ablations.train:train_scalar_joint" in out


def test_list_imports_no_plugin():
    code = ("import sys, contextlib, io; from thomas_env.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()): assert main(['list']) == 0\n"
            "bad = [m for m in sys.modules if m == 'torch' or m.startswith('predictors')]\n"
            "assert not bad, bad")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=REPO, timeout=120)
    assert res.returncode == 0, res.stderr


def test_paper_tables_read_the_registry():
    assert set(paper.PUBLISHED_ROWS) == set(registry_mod.PAPER_TABLES)
    for table, rows in paper.PUBLISHED_ROWS.items():
        declared = {s.id for s in registry_mod.BUILTINS.values() if table in s.tables}
        assert {r.predictor for r in rows} == declared, table
        assert paper.table_rows(table) == rows
    assert dict(paper.PAPER_ENTRY_POINTS) == {
        s.id: s.entry_point for s in registry_mod.BUILTINS.values() if s.tables}


def test_every_builtin_trainer_resolves(one_torch_thread):
    assert dict(TRAINERS) == TRAINABLE
    for pid, ep in TRAINABLE.items():
        fn = get_trainer(pid)
        mod, _, attr = ep.partition(":")
        assert callable(fn) and fn is getattr(importlib.import_module(mod), attr)
    with pytest.raises(ConfigError, match="no trainer for predictor 'constant-velocity-v0'"):
        get_trainer("constant-velocity-v0")


def test_registering_an_id_twice_raises():
    pid = "registry-twice-v0"
    try:
        thomas_env.register_predictor(pid, "predictors.kinematic:CTRAPredictor",
                                      trainer="pkg.train:train")
        # the same registration again: a no-op
        thomas_env.register_predictor(pid, "predictors.kinematic:CTRAPredictor")
        thomas_env.register_predictor(pid, "predictors.kinematic:CTRAPredictor",
                                      trainer="pkg.train:train")
        with pytest.raises(ConfigError, match="already registered"):
            thomas_env.register_predictor(pid, "predictors.constant_velocity:"
                                          "ConstantVelocityPredictor")
        with pytest.raises(ConfigError, match="other metadata"):
            thomas_env.register_predictor(pid, "predictors.kinematic:CTRAPredictor",
                                          trainer="other.train:train")
        with pytest.raises(ConfigError, match="already registered"):
            thomas_env.register_predictor("thomas-v0", "predictors.thomas:ThomasMarginalPredictor")
        thomas_env.register_predictor(pid, "predictors.constant_velocity:"
                                      "ConstantVelocityPredictor", override=True)
        spec = registry_mod.predictor_spec(pid)
        assert spec.trainer is None and spec.entry_point.endswith("ConstantVelocityPredictor")
    finally:
        registry_mod.registry.pop(pid, None)


def test_register_predictor_takes_metadata():
    pid = "registry-meta-v0"
    try:
        thomas_env.register_predictor(
            pid, "predictors.kinematic:CTRAPredictor", description="demo", tables=("table1",),
            trainer="predictors.thomas.train:train", checkpoint="weights/demo.pt")
        spec = registry_mod.predictor_spec(pid)
        assert (spec.trainer, spec.tables, spec.checkpoint, spec.builtin, spec.source) == (
            "predictors.thomas.train:train", ("table1",), "weights/demo.pt", False,
            "register_predictor")
        # the checkpoint stays a default keyword of the entry point, as before
        assert spec.kwargs == {"checkpoint": "weights/demo.pt"}
        assert TRAINERS[pid] == "predictors.thomas.train:train"
        assert get_trainer(pid) is get_trainer("thomas-v0")
        rows = paper.table_rows("table1")
        assert rows[:len(paper.TABLE1)] == paper.TABLE1 and rows[-1].predictor == pid
        assert pid in paper.table_predictors() and pid in paper.PAPER_ENTRY_POINTS
        assert pid not in [r.predictor for r in paper.table_rows("table2")]
        with pytest.raises(ConfigError, match="unknown"):
            thomas_env.register_predictor("registry-bad-v0", "m:a", tables=("table9",))
        with pytest.raises(ConfigError, match="module:function"):
            thomas_env.register_predictor("registry-bad-v0", "m:a", trainer="no_colon")
    finally:
        registry_mod.registry.pop(pid, None)
    assert "registry-bad-v0" not in registry_mod.registry


def test_register_trainer_sets_the_spec():
    pid = "thomas-collision-aware-v0"
    assert pid not in TRAINERS
    try:
        register_trainer(pid, "predictors.thomas.train:train")
        assert registry_mod.predictor_spec(pid).trainer == "predictors.thomas.train:train"
        assert pid in TRAINERS and pid not in TRAINERS.extra
        with pytest.raises(ConfigError, match="already registered"):
            register_trainer(pid, "other.module:train")
    finally:
        del TRAINERS[pid]
    assert registry_mod.predictor_spec(pid).trainer is None
    assert registry_mod.BUILTINS[pid].trainer is None  # the built-in table is left alone


@pytest.fixture
def entry_point_plugin(tmp_path):
    """A package with ``thomas_env.predictors`` and ``thomas_env.trainers`` entry points, on
    ``sys.path``."""
    pkg = tmp_path / "registry_demo_plugin"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        "import numpy as np\n"
        "from thomas_env.datatypes import JointPrediction\n"
        "from thomas_env.predictor import Predictor\n\n\n"
        "class Stay(Predictor):\n"
        "    def predict(self, snap):\n"
        "        xy = np.repeat(snap.current_xy[None, :, None], snap.future_steps, axis=2)\n"
        "        return JointPrediction(trajectories=xy, probabilities=np.ones(1))\n\n\n"
        "def train(scenes, **kw):\n"
        "    return {'epochs': 0, 'minutes': 0.0, 'checkpoint': None}\n")
    info = tmp_path / "registry_demo_plugin-0.2.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: registry-demo-plugin\n"
                                   "Version: 0.2.0\n")
    (info / "entry_points.txt").write_text(
        f"[thomas_env.predictors]\n{PLUGIN_ID} = registry_demo_plugin:Stay\n\n"
        f"[thomas_env.trainers]\n{PLUGIN_ID} = registry_demo_plugin:train\n")
    sys.path.insert(0, str(tmp_path))
    importlib.invalidate_caches()
    try:
        yield PLUGIN_ID
    finally:
        sys.path.remove(str(tmp_path))
        importlib.invalidate_caches()
        registry_mod.registry.pop(PLUGIN_ID, None)
        sys.modules.pop("registry_demo_plugin", None)
        registry_mod.refresh_entry_points()


def test_entry_point_plugin_gets_a_spec(entry_point_plugin, capsys):
    registry_mod.refresh_entry_points()
    assert "registry_demo_plugin" not in sys.modules  # found without importing it
    rows = {r["id"]: r for r in _list_json(capsys)}
    r = rows[entry_point_plugin]
    assert r["builtin"] is False and r["entry_point"] == "registry_demo_plugin:Stay"
    assert r["source"] == "entry point (registry-demo-plugin 0.2.0)"
    assert r["trainer"] == "registry_demo_plugin:train"
    assert r["tables"] == [] and r["checkpoint"] is None
    assert BUILTIN_IDS <= set(rows)
    assert "registry_demo_plugin" not in sys.modules
    assert main(["list"]) == 0
    assert f"{entry_point_plugin} (entry point (registry-demo-plugin 0.2.0))" in (
        capsys.readouterr().out)
    assert get_trainer(entry_point_plugin)([])["epochs"] == 0
    p = thomas_env.make_predictor(entry_point_plugin)
    assert type(p).__module__ == "registry_demo_plugin" and p.name == entry_point_plugin


def _imports(tree: ast.AST, module: str, is_pkg: bool) -> set[str]:
    pkg = module.split(".") if is_pkg else module.split(".")[:-1]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = (".".join(pkg[: len(pkg) - node.level + 1] + [node.module or ""])
                    if node.level else node.module or "")
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(
                node.func, "id", None)) == "import_module" and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            out.add(node.args[0].value)
    return out


@pytest.mark.parametrize("package", ["predictors", "scenarios"])
def test_no_plugin_module_imports_the_cli(package):
    offenders = []
    files = sorted((REPO / package).rglob("*.py"))
    assert files
    for f in files:
        parts = list(f.relative_to(REPO).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        module = ".".join(parts[:-1] if is_pkg else parts)
        names = _imports(ast.parse(f.read_text(encoding="utf-8")), module, is_pkg)
        bad = sorted(n for n in names if n == "thomas_env.cli" or n == "thomas_env.commands"
                     or n.startswith(("thomas_env.commands.", "thomas_env.cli.")))
        if bad:
            offenders.append(f"{module}: {bad}")
    assert not offenders, offenders


def test_readme_table_of_predictors_is_the_registry():
    """The README's table of built-in predictors is ``thomas-env list --markdown``."""
    from pathlib import Path

    from thomas_env.commands.list import markdown_table
    from thomas_env.predictor import BUILTINS

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert markdown_table([BUILTINS[i] for i in BUILTINS]) in readme
