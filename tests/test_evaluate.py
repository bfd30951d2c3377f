"""Evaluation runner and the ``evaluate`` / ``benchmark`` commands."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

import thomas_env
import thomas_env.data as data_mod
from predictors.constant_velocity import ConstantVelocityPredictor
from predictors.kinematic import CTRAPredictor
from thomas_env.cli import main
from thomas_env.datatypes import JointPrediction, Snapshot
from thomas_env.errors import ConfigError, PredictorError
from thomas_env.evaluation import (
    TABLE_METRICS,
    EvaluationConfig,
    RunOptions,
    evaluate,
    write_result,
)
from thomas_env.metrics import MetricConfig, aggregate, build_inputs, compute_metrics
from thomas_env.predictor import Predictor, predictor_from_function
from thomas_env.testing import synthetic_scene

KEYS = ("minADE", "minFDE", "MR", "minSADE", "minSFDE", "SMR", "SCR", "cSMR")
RATE_KEYS = ("MR", "SMR", "SCR", "cSMR")


def make_scenes(n: int = 7):
    return [
        synthetic_scene(num_agents=3 + (i % 5), seed=i, with_pedestrian=i % 2 == 0)
        for i in range(n)
    ]


@pytest.fixture
def scenes():
    return make_scenes()


class NaNOn(Predictor):
    """Constant velocity, but NaN for the case ``bad_case``."""

    name = "nan-on-case"

    def __init__(self, bad_case: str = "synthetic/4") -> None:
        self.bad_case = bad_case
        self._cv = ConstantVelocityPredictor()

    def predict(self, snap: Snapshot) -> JointPrediction:
        p = self._cv.predict(snap)
        if snap.scene_id == self.bad_case:
            tr = p.trajectories.copy()
            tr[0, 0, -1, 0] = np.nan
            return JointPrediction(trajectories=tr, probabilities=p.probabilities)
        return p


class RaisesOn(NaNOn):
    name = "raises-on-case"

    def predict(self, snap):
        if snap.scene_id == self.bad_case:
            raise ValueError("boom")
        return self._cv.predict(snap)


@pytest.fixture
def fake_data(monkeypatch, scenes):
    """Make ``thomas_env.data.load_scenes`` return the synthetic scenes (records the call)."""
    calls = []

    def load(path=None, *, split="val", max_cases=None, **kw):
        calls.append({"path": path, "split": split, "max_cases": max_cases})
        return scenes if max_cases is None else scenes[:max_cases]

    monkeypatch.setattr(data_mod, "load_scenes", load, raising=False)
    return calls


@pytest.mark.parametrize("collision", ["circles", "boxes"])
def test_runner_matches_compute_metrics(scenes, collision):
    preds = {"cv": ConstantVelocityPredictor(), "ctra": CTRAPredictor()}
    res = evaluate(list(preds.values()), scenes,
                   EvaluationConfig(metric=MetricConfig(collision=collision), batch_size=3),
                   RunOptions(progress=False))
    assert [r.predictor for r in res.results] == ["constant-velocity-v0", "kinematic-ctra-v0"]
    for r, p in zip(res.results, preds.values(), strict=True):
        direct = p.predict_batch([Snapshot.from_scene(s) for s in scenes])
        values = compute_metrics(build_inputs(scenes, direct, k=6),
                                 MetricConfig(k=6, collision=collision))
        expect = aggregate(values)
        summary = r.summary()
        for name, mv in values.items():
            np.testing.assert_allclose(r.values[name], mv.value, atol=1e-12)
            np.testing.assert_array_equal(r.valid[name], mv.valid)
            if np.isnan(expect[name]):
                assert np.isnan(summary[name])
            else:
                assert summary[name] == pytest.approx(expect[name], abs=1e-12)
        assert r.num_cases == expect["cases"] == len(scenes)
        assert r.case_ids == tuple(s.scene_id for s in scenes)
        assert (r.ms_per_case >= 0).all() and len(r.ms_per_case) == len(scenes)
    assert res.kernel == collision
    assert res.rows()[0]["notes"]["SCR"].startswith(f"kernel={collision}")


def test_multimodal_baseline_beats_constant_velocity_on_accelerating_agents(scenes):
    # synthetic agents have constant accelerations: CTRA's nominal mode tracks them
    rows = {r["predictor"]: r for r in evaluate(["constant-velocity-v0", "kinematic-ctra-v0"],
                                                scenes, run=RunOptions(progress=False)).rows()}
    assert rows["kinematic-ctra-v0"]["minFDE"] < rows["constant-velocity-v0"]["minFDE"]
    assert rows["kinematic-ctra-v0"]["num_modes"] == 6


def test_nan_prediction_names_predictor_case_and_field(scenes):
    with pytest.raises(PredictorError) as info:
        evaluate([NaNOn()], scenes, EvaluationConfig(batch_size=4), RunOptions(progress=False))
    e = info.value
    assert (e.predictor, e.case, e.field) == ("nan-on-case", "synthetic/4", "trajectories")
    assert "NaN" in str(e) and "synthetic/4" in str(e) and "nan-on-case" in str(e)


def test_raising_predictor_is_wrapped_with_predictor_and_case(scenes):
    with pytest.raises(PredictorError) as info:
        evaluate([RaisesOn()], scenes, EvaluationConfig(batch_size=4), RunOptions(progress=False))
    e = info.value
    assert (e.predictor, e.case) == ("raises-on-case", "synthetic/4")
    assert "ValueError" in str(e) and "boom" in str(e)


def test_wrong_number_of_predictions(scenes):
    class Short(ConstantVelocityPredictor):
        name = "short-batch"

        def predict_batch(self, snaps):
            return super().predict_batch(snaps)[:-1]

    with pytest.raises(PredictorError) as info:
        evaluate([Short()], scenes, run=RunOptions(progress=False))
    assert info.value.field == "predict_batch" and info.value.predictor == "short-batch"


def test_bad_settings_raise_config_error(scenes):
    with pytest.raises(ConfigError):
        evaluate(["constant-velocity-v0"], [], run=RunOptions(progress=False))
    with pytest.raises(ConfigError):
        evaluate(["constant-velocity-v0"], scenes,
                 EvaluationConfig(metric=MetricConfig(collision="spheres")),
                 RunOptions(progress=False))
    with pytest.raises(ConfigError):
        evaluate(["no-such-predictor-v0"], scenes, run=RunOptions(progress=False))
    with pytest.raises(ConfigError):
        evaluate(["constant-velocity-v0"], scenes, run=RunOptions(backend="mpi", progress=False))


@pytest.mark.parametrize(("cls", "kw", "message"), [
    (EvaluationConfig, {"batch_size": 0}, "EvaluationConfig.batch_size=0; must be an integer"),
    (EvaluationConfig, {"future_steps": 1.5}, "EvaluationConfig.future_steps=1.5;"),
    (EvaluationConfig, {"metric": {"k": 6}}, "EvaluationConfig.metric={'k': 6}; must be a"),
    (EvaluationConfig, {"conditional": 1}, "EvaluationConfig.conditional=1; must be True"),
    (MetricConfig, {"metrics": "MR"}, "MetricConfig.metrics='MR'"),
    (RunOptions, {"workers": 0}, "RunOptions.workers=0; must be an integer >= 1"),
    (RunOptions, {"threads": -1}, "RunOptions.threads=-1;"),
    (RunOptions, {"backend": "mpi"}, "RunOptions.backend='mpi'; choose one of"),
    (RunOptions, {"progress": "yes"}, "RunOptions.progress='yes'; must be True or False"),
    (RunOptions, {"out_dir": 3}, "RunOptions.out_dir=3; must be a path"),
    (RunOptions, {"resume": True}, "RunOptions.resume needs an output folder"),
])
def test_config_errors_name_the_field(cls, kw, message):
    with pytest.raises(ConfigError) as info:
        cls(**kw)
    assert message in str(info.value)


def test_evaluation_config_holds_the_metric_config(scenes):
    cfg = EvaluationConfig(metric=MetricConfig(k=3, collision="boxes", metrics=["minFDE", "MR"]),
                           batch_size=np.int64(4))
    assert cfg.metric.metrics == ("minFDE", "MR") and type(cfg.batch_size) is int
    # the flat record of the results and of a run's manifest, as before the nesting
    assert cfg.settings() == {"k": 3, "collision": "boxes", "miss": "interaction",
                              "miss_speed": "own", "future_steps": 30, "history_steps": 10,
                              "batch_size": 4, "metrics": ["minFDE", "MR"],
                              "conditional": False}
    other = EvaluationConfig(metric=MetricConfig(unsized_rule="ignore", chunk_cases=8))
    assert other.settings()["unsized_rule"] == "ignore" and "chunk_cases" not in other.settings()
    res = evaluate(["constant-velocity-v0"], scenes, cfg, RunOptions(progress=False))
    assert {k: res.settings[k] for k in ("k", "collision", "batch_size", "metrics")} == {
        "k": 3, "collision": "boxes", "batch_size": 4, "metrics": ["minFDE", "MR"]}
    assert RunOptions().resolved_backend == "sequential"
    assert RunOptions(workers=2).resolved_backend == "process"
    with pytest.raises(ConfigError, match="must be an EvaluationConfig"):
        evaluate(["constant-velocity-v0"], scenes, {"k": 6})
    with pytest.raises(ConfigError, match="must be a RunOptions"):
        evaluate(["constant-velocity-v0"], scenes, run={"progress": False})


def test_repeated_names_stay_distinct(scenes):
    res = evaluate([CTRAPredictor(), CTRAPredictor(modes=((0.0, 0.0),))], scenes,
                   run=RunOptions(progress=False))
    assert [r.predictor for r in res.results] == ["kinematic-ctra-v0", "kinematic-ctra-v0#2"]


def test_process_pool_gives_the_sequential_numbers(scenes):
    seq = evaluate(["constant-velocity-v0", "kinematic-ctra-v0"], scenes,
                   EvaluationConfig(batch_size=2), RunOptions(progress=False))
    par = evaluate(["constant-velocity-v0", "kinematic-ctra-v0"], scenes,
                   EvaluationConfig(batch_size=2), RunOptions(workers=2, progress=False))
    assert par.settings["backend"] == "process"
    for a, b in zip(seq.results, par.results, strict=True):
        for name in a.values:
            np.testing.assert_array_equal(a.values[name], b.values[name])
            np.testing.assert_array_equal(a.valid[name], b.valid[name])


@pytest.mark.parametrize("workers", [1, 2])
def test_keep_predictions_returns_what_was_scored(scenes, workers, tmp_path):
    run = RunOptions(workers=workers, progress=False, keep_predictions=True)
    res = evaluate(["constant-velocity-v0", "kinematic-ctra-v0"], scenes,
                   EvaluationConfig(batch_size=3), run)
    for r, p in zip(res.results, (ConstantVelocityPredictor(), CTRAPredictor()), strict=True):
        assert r.predictions is not None and len(r.predictions) == len(scenes)
        want = p.predict_batch([Snapshot.from_scene(s) for s in scenes])
        for got, exp in zip(r.predictions, want, strict=True):
            np.testing.assert_array_equal(got.trajectories, exp.trajectories)
            np.testing.assert_array_equal(got.probabilities, exp.probabilities)
    plain = evaluate(["constant-velocity-v0"], scenes, run=RunOptions(progress=False))
    assert plain.results[0].predictions is None
    assert '"predictions"' not in res.to_json()  # never serialised
    with pytest.raises(ConfigError, match="keep_predictions"):
        RunOptions(out_dir=tmp_path, resume=True, keep_predictions=True)
    with pytest.raises(ConfigError, match="keep_predictions"):
        RunOptions(keep_predictions="yes")


def test_process_pool_keeps_predictor_error_fields(scenes):
    with pytest.raises(PredictorError) as info:
        evaluate([NaNOn()], scenes, EvaluationConfig(batch_size=2),
                 RunOptions(workers=2, progress=False))
    assert (info.value.predictor, info.value.case, info.value.field) == (
        "nan-on-case", "synthetic/4", "trajectories")


def test_unpicklable_predictor_with_workers_is_a_config_error(scenes):
    p = predictor_from_function(lambda s: ConstantVelocityPredictor().predict(s), name="lam")
    with pytest.raises(ConfigError, match="workers"):
        evaluate([p], scenes, run=RunOptions(workers=2, progress=False))


def test_ray_backend_without_ray_says_so(scenes, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(ConfigError, match="pip install 'thomas-env\\[ray\\]'"):
        evaluate(["constant-velocity-v0"], scenes, run=RunOptions(backend="ray", progress=False))


def test_ray_backend_matches_sequential(scenes):
    pytest.importorskip("ray")
    seq = evaluate(["kinematic-ctra-v0"], scenes, run=RunOptions(progress=False))
    par = evaluate(["kinematic-ctra-v0"], scenes, EvaluationConfig(batch_size=3),
                   RunOptions(backend="ray", workers=2, progress=False))
    for name in seq.results[0].values:
        np.testing.assert_array_equal(seq.results[0].values[name], par.results[0].values[name])


def test_outputs_parse(tmp_path, scenes):
    res = evaluate(["constant-velocity-v0", "kinematic-ctra-v0"], scenes,
                   run=RunOptions(progress=False))
    paths = write_result(res, tmp_path / "out")
    obj = json.loads(paths["json"].read_text())
    assert [r["predictor"] for r in obj["results"]] == [r.predictor for r in res.results]
    rows = list(csv.DictReader(io.StringIO(paths["csv"].read_text())))
    assert len(rows) == 2
    assert float(rows[1]["minFDE"]) == pytest.approx(obj["results"][1]["minFDE"])
    md = paths["markdown"].read_text()
    assert "| predictor |" in md and "MR [%]" in md and "minSADE [m]" in md
    lines = paths["cases"].read_text().splitlines()
    assert len(lines) == 2 * len(scenes)
    recs = [json.loads(x) for x in lines]
    assert {r["case"] for r in recs} == {s.scene_id for s in scenes}
    # per-case lines average back to the summary
    ctra = [r["minADE"] for r in recs if r["predictor"] == "kinematic-ctra-v0"]
    assert np.mean(ctra) == pytest.approx(obj["results"][1]["minADE"])


def test_markdown_shows_rates_in_percent(scenes):
    from thomas_env.evaluation import to_markdown

    res = evaluate(["constant-velocity-v0"], scenes, run=RunOptions(progress=False))
    row = next(line for line in to_markdown(res).splitlines()
               if line.startswith("| constant-velocity-v0"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3] == f"{100 * res.rows()[0]['MR']:.1f}"
    assert cells[1] == f"{res.rows()[0]['minADE']:.2f}"


# ------------------------------------------------------------------------- CLI


def _one_json(capsys) -> dict:
    out = capsys.readouterr().out
    obj = json.loads(out)  # exactly one object: json.loads fails on trailing text
    assert out.strip().count("\n") == 0
    return obj


def test_evaluate_json_shape(fake_data, capsys):
    code = main(["evaluate", "--predictor", "constant-velocity-v0", "--predictor",
                 "kinematic-ctra-v0", "--json", "--max-cases", "5", "--no-progress"])
    assert code == 0
    obj = _one_json(capsys)
    # every case is loaded, then 5 are taken evenly spread over the split
    assert fake_data[-1] == {"path": None, "split": "val", "max_cases": None}
    assert [r["predictor"] for r in obj["results"]] == ["constant-velocity-v0",
                                                         "kinematic-ctra-v0"]
    for r in obj["results"]:
        assert r["cases"] == 5
        for key in KEYS:
            assert isinstance(r[key], float)
        for key in RATE_KEYS:
            assert 0.0 <= r[key] <= 1.0
        assert r["kernel"] == "circles"
    assert obj["kernel"] == "circles"
    assert obj["settings"]["k"] == 6 and obj["settings"]["split"] == "val"
    assert set(TABLE_METRICS) == set(KEYS)


def test_evaluate_options_reach_the_runner(fake_data, capsys, tmp_path):
    code = main(["evaluate", "-p", "kinematic-ctra-v0", "--data", str(tmp_path), "--split",
                 "train", "--k", "1", "--collision", "boxes", "--future-steps", "20", "--json"])
    assert code == 0
    obj = _one_json(capsys)
    assert fake_data[-1]["path"] == str(tmp_path) and fake_data[-1]["split"] == "train"
    assert obj["kernel"] == "boxes" and obj["settings"]["k"] == 1
    assert obj["settings"]["future_steps"] == 20
    assert obj["results"][0]["notes"]["SCR"].startswith("kernel=boxes")


def test_evaluate_table_and_out_files(fake_data, capsys, tmp_path):
    out = tmp_path / "res"
    code = main(["evaluate", "-p", "constant-velocity-v0", "--out", str(out), "--no-progress"])
    assert code == 0
    text = capsys.readouterr().out
    assert "constant-velocity-v0" in text and "[%]" in text and "circles" in text
    for name in ("results.md", "results.csv", "results.json", "cases.jsonl"):
        assert (out / name).is_file()
    json.loads((out / "results.json").read_text())
    assert len((out / "cases.jsonl").read_text().splitlines()) == 7


def test_evaluate_predictor_error_is_one_line_exit_2(fake_data, capsys):
    thomas_env.register_predictor("nan-on-case-v0", entry_point=NaNOn, override=True)
    code = main(["evaluate", "-p", "nan-on-case-v0", "--json", "--no-progress"])
    assert code == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    err = cap.err.strip().splitlines()[-1]
    assert err.startswith("error:") and "nan-on-case-v0" in err and "synthetic/4" in err
    assert "trajectories" in err


def test_benchmark_runs_every_loadable_builtin(fake_data, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(["benchmark", "--json", "--no-progress", "--max-cases", "3"])
    assert code == 0
    obj = _one_json(capsys)
    from thomas_env.predictor import BUILTINS

    got = [r["predictor"] for r in obj["results"]]
    skipped = [s["predictor"] for s in obj["skipped"]]
    assert sorted(got + skipped) == sorted(BUILTINS)
    assert {"constant-velocity-v0", "kinematic-ctra-v0"} <= set(got)
    assert fake_data[-1]["path"] is None and fake_data[-1]["split"] == "val"
    assert (tmp_path / "benchmark-out" / "results.json").is_file()
    for r in obj["results"]:
        assert all(k in r for k in KEYS) and r["cases"] == 3


# ------------------------------------------------------------------ real files


def test_evaluate_on_interaction_track_file(interaction_tracks, capsys, tmp_path):
    code = main(["evaluate", "-p", "constant-velocity-v0", "--data", str(interaction_tracks),
                 "--json", "--no-progress", "--out", str(tmp_path)])
    assert code == 0
    obj = _one_json(capsys)
    (row,) = obj["results"]
    assert row["predictor"] == "constant-velocity-v0" and row["cases"] >= 1
    recs = [json.loads(x) for x in (tmp_path / "cases.jsonl").read_text().splitlines()]
    assert len(recs) == row["cases"]
    # the file's first windows hold one car at a constant 10 m/s along +x: CV is exact there
    single = [r for r in recs if r["agents"] == 1]
    assert single and all(r["minADE"] == pytest.approx(0.0, abs=1e-9) for r in single)


def test_benchmark_on_bundled_default_data(capsys, tmp_path):
    import scenarios

    if not hasattr(scenarios, "default_data_dir"):
        pytest.skip("scenarios.default_data_dir() is not available yet")
    from pathlib import Path

    root = Path(scenarios.default_data_dir())
    if not (root / "val").is_dir():
        pytest.skip(f"bundled default data has no val/ folder at {root}")
    code = main(["benchmark", "--json", "--no-progress", "--max-cases", "8",
                 "--out", str(tmp_path / "b")])
    assert code == 0
    obj = _one_json(capsys)
    got = {r["predictor"]: r for r in obj["results"]}
    assert {"constant-velocity-v0", "kinematic-ctra-v0"} <= set(got)
    for r in got.values():
        assert 1 <= r["cases"] <= 8
        assert all(isinstance(r[k], float) for k in KEYS)
    assert (tmp_path / "b" / "cases.jsonl").is_file()


def test_evaluate_loads_a_checkpoint_and_names_the_row(capsys):
    from predictors.thomas.predictor import DEFAULT_CHECKPOINT

    code = main(["evaluate", "-p", "thomas-v0", "-c", str(DEFAULT_CHECKPOINT), "--max-cases", "2",
                 "--json", "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0, out
    rows = json.loads(out)["results"]
    assert [r["predictor"] for r in rows] == [f"thomas-v0[{DEFAULT_CHECKPOINT.name}]"]
    assert rows[0]["cases"] == 2


@pytest.mark.parametrize(("args", "message"), [
    (["-p", "constant-velocity-v0", "-p", "thomas-v0", "-c", "x.pt"], "write ID=PATH"),
    (["-p", "thomas-v0", "-c", "ilvm-v0=x.pt"], "is not one of the --predictor ids"),
    (["-p", "thomas-v0", "-c", "no-such-file.pt"], "no such file"),
])
def test_evaluate_checkpoint_errors_are_clear(args, message, capsys):
    assert main(["evaluate", *args, "--max-cases", "1", "--no-progress"]) == 2
    assert message in capsys.readouterr().err


def test_by_scenario_breakdown_matches_the_per_case_values():
    import dataclasses

    scenes = [dataclasses.replace(s, source=dataclasses.replace(
        s.source, scenario="A" if i % 3 else "B", case_id=i)) for i, s in enumerate(make_scenes(7))]
    res = evaluate(["constant-velocity-v0"], scenes, run=RunOptions(progress=False))
    r = res.results[0]
    groups = r.by_scenario()
    assert list(groups) == ["B", "A"]  # first-seen order
    assert groups["B"]["cases"] == 3 and groups["A"]["cases"] == 4
    for g, row in groups.items():
        sel = np.array([c.startswith(g + "/") for c in r.case_ids])
        for name in ("minFDE", "SMR", "SCR"):
            ok = r.valid[name] & sel
            assert row[name] == pytest.approx(r.values[name][ok].mean())
    rows = res.scenario_rows()
    assert {(x["predictor"], x["scenario"]) for x in rows} == {
        ("constant-velocity-v0", "A"), ("constant-velocity-v0", "B")}
    # the case-weighted mean of the groups is the overall mean
    total = sum(row["minFDE"] * row["cases"] for row in groups.values()) / 7
    assert total == pytest.approx(r.mean("minFDE"))


def test_evaluate_by_scenario_json(capsys):
    code = main(["evaluate", "-p", "constant-velocity-v0", "--max-cases", "4", "--by-scenario",
                 "--json", "--no-progress"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["by_scenario"] and sum(r["cases"] for r in out["by_scenario"]) == 4
    assert {"scenario", "SMR", "SCR", "cSMR", "minSFDE"} <= set(out["by_scenario"][0])


def test_former_keyword_arguments_name_where_they_went():
    from thomas_env.evaluation import run_benchmark

    scenes = [synthetic_scene(num_agents=3)]
    with pytest.raises(ConfigError) as e:
        evaluate(["constant-velocity-v0"], scenes, k=3, workers=2, batch_size=4, bogus=1)
    msg = str(e.value)
    assert "k -> EvaluationConfig(metric=MetricConfig(k=...))" in msg
    assert "workers -> RunOptions(workers=...)" in msg
    assert "batch_size -> EvaluationConfig(batch_size=...)" in msg
    assert "bogus: not an option" in msg
    with pytest.raises(ConfigError, match=r"max_cases -> BenchmarkConfig\(max_cases=...\); "
                                          r"collision -> EvaluationConfig\(metric="):
        run_benchmark(max_cases=3, collision="boxes", scenes=scenes)


def test_bundled_weights_are_the_checkpoints_trained_on_the_bundled_data():
    from thomas_env.commands.evaluate import bundled_weights, note_bundled_weights

    ids = ["thomas-v0", "thomas-realistic-v0", "constant-velocity-v0", "ilvm-v0",
           "ilvm-realistic-v0", "thomas-collision-aware-v0", "no-such-predictor-v0",
           CTRAPredictor()]
    assert bundled_weights(ids) == ["thomas-v0", "ilvm-v0", "thomas-collision-aware-v0"]
    assert note_bundled_weights(ids, None) is None
    assert note_bundled_weights(ids, "default") is None
    assert note_bundled_weights(["thomas-realistic-v0", "kinematic-ctra-v0"], "d/") is None
    note = note_bundled_weights(ids, "my-download/")
    assert note.startswith("note: thomas-v0, ilvm-v0, thomas-collision-aware-v0 run weights "
                           "trained on the bundled generated highway-env scenes only")
    assert "--data my-download/" in note and "thomas-realistic-v1 built-ins" in note


def test_evaluate_notes_bundled_weights_on_other_data(fake_data, capsys, tmp_path):
    import shutil

    from predictors.thomas.predictor import DEFAULT_CHECKPOINT

    base = ["evaluate", "-p", "thomas-v0", "-p", "thomas-realistic-v0", "--max-cases", "1",
            "--json", "--no-progress"]
    assert main([*base, "--data", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "note: thomas-v0 runs weights trained on the bundled generated" in err
    assert "thomas-realistic-v0 run" not in err
    assert main(base) == 0  # the bundled default data: no note
    assert "note:" not in capsys.readouterr().err
    own = shutil.copy(DEFAULT_CHECKPOINT, tmp_path / "mine.pt")
    assert main([*base, "--data", str(tmp_path), "-c", f"thomas-v0={own}"]) == 0
    assert "note:" not in capsys.readouterr().err  # a checkpoint of the user's: no note
