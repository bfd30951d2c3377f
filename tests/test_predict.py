"""``thomas-env predict``: INTERPRET leaderboard files (layout, modes, decimals, formats, resume),
their round trip through ``thomas-env score`` against ``evaluate``, the test splits and the
conditional track (reader, writer, submissions)."""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from thomas_env.cli import main
from thomas_env.data import default_data_dir, load_scenes, read_case_file, spread_subset
from thomas_env.data.interaction import write_case_file
from thomas_env.datatypes import JointPrediction
from thomas_env.errors import DataError
from thomas_env.evaluation import EvaluationConfig, RunOptions, evaluate
from thomas_env.evaluation.conditional import conditional_case
from thomas_env.evaluation.leaderboard import case_rows, header
from thomas_env.evaluation.submission import score_submission
from thomas_env.predictor import predictor_from_function, register_predictor, registry

REPO = Path(__file__).resolve().parents[1]
FIXED = ["case_id", "track_id", "frame_id", "timestamp_ms", "track_to_predict",
         "interesting_agent"]
#: our metric -> INTERPRET name, the scene-level numbers the round trip must reproduce
SCENE_METRICS = {"minSADE": "minJointADE", "minSFDE": "minJointFDE", "SMR": "minJointMR",
                 "SCR": "CrossCollisionRate", "cSMR": "ConsistentMinJointMR"}


def _run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def val_scenes():
    return load_scenes(None, split="val")


def _by_scenario(scenes):
    out: dict[str, list] = {}
    for s in scenes:
        out.setdefault(s.source.scenario, []).append(s)
    return out


def make_root(root: Path, scenes, per_scenario=5, maps=True, skip_map=()):
    """A v1.2 root with ``val/``, ``test_multi-agent/`` and ``test_conditional-multi-agent/``
    made of ``per_scenario`` bundled val cases of each scenario; the test files mark an ego
    (``interesting_agent``) by the rule of ``evaluate --conditional``."""
    bundled = default_data_dir() / "maps"
    (root / "maps").mkdir(parents=True)
    for sc, group in sorted(_by_scenario(scenes).items()):
        sub = spread_subset(group, per_scenario)
        marked = [conditional_case(s)[0] for s in sub]
        for folder, name, kind, what in (
            ("val", f"{sc}_val.csv", "val", sub),
            ("test_multi-agent", f"{sc}_obs.csv", "obs", marked),
            ("test_conditional-multi-agent", f"{sc}_obs.csv", "obs_conditional", marked),
        ):
            (root / folder).mkdir(exist_ok=True)
            write_case_file(what, root / folder / name, kind=kind)
        if maps and sc not in skip_map:
            os.symlink(bundled / f"{sc}.osm", root / "maps" / f"{sc}.osm")
    return root


@pytest.fixture(scope="module")
def root(tmp_path_factory, val_scenes):
    return make_root(tmp_path_factory.mktemp("v12"), val_scenes)


def read_members(out: Path) -> dict[str, str]:
    """member name -> text, for a zip or a folder of CSVs."""
    if out.is_dir():
        return {p.name: p.read_text() for p in sorted(out.iterdir())}
    with zipfile.ZipFile(out) as zf:
        return {n: zf.read(n).decode() for n in sorted(zf.namelist())}


def rows_of(text: str) -> list[dict]:
    return list(csv.DictReader(io.StringIO(text)))


@pytest.fixture
def fn_predictor():
    """Register test predictors made from functions; removed afterwards."""
    made = []

    def make(pid, fn, num_modes=1, supports_condition=False):
        register_predictor(pid, entry_point=lambda: predictor_from_function(
            fn, num_modes=num_modes, supports_condition=supports_condition), override=True)
        made.append(pid)
        return pid

    yield make
    for pid in made:
        registry.pop(pid, None)


def _cv(snapshot, n_modes=1, probs=None, yaw=False, shift=1.0):
    """Constant velocity from the last two history steps; mode m is moved by ``shift * m``
    metres along y."""
    h = snapshot.history
    v = np.stack([h.x[:, -1] - h.x[:, -2], h.y[:, -1] - h.y[:, -2]], -1)
    steps = np.arange(1, snapshot.future_steps + 1)[None, :, None]
    base = snapshot.current_xy[:, None, :] + v[:, None, :] * steps  # (A, T, 2)
    tr = np.stack([base + np.array([0.0, shift * m]) for m in range(n_modes)])
    p = np.full(n_modes, 1.0 / n_modes) if probs is None else np.asarray(probs, float)
    y = None
    if yaw:
        y = np.broadcast_to(np.arange(n_modes, dtype=float)[:, None, None] + 10.0,
                            tr.shape[:3]).copy()
    return JointPrediction(trajectories=tr, probabilities=p, yaw=y)


# -- 1. layout ---------------------------------------------------------------------------------


def test_test_split_layout_columns_frames_timestamps_and_ego_rows(root, tmp_path, capsys):
    out = tmp_path / "sub.zip"
    code, stdout, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root,
                             "--split", "test", "--out", out, "--json")
    assert code == 0, err
    summary = json.loads(stdout)
    members = read_members(out)
    obs = sorted((root / "test_multi-agent").glob("*_obs.csv"))
    assert sorted(members) == [p.name.replace("_obs.csv", "_sub.csv") for p in obs]
    assert summary["files"] == sorted(members) and summary["scenarios"] == len(obs)
    assert summary["modes"] == 1 and summary["decimals"] == 3
    assert summary["predictor"] == "constant-velocity-v0" and summary["conditional"] is False
    # one mode: x1,y1,psi_rad1 only, and the CrossCollisionRate note on stderr and in JSON
    assert any("divides by 6" in n for n in summary["notes"])
    assert "divides by 6" in err
    total = 0
    for p in obs:
        text = members[p.name.replace("_obs.csv", "_sub.csv")]
        assert text.splitlines()[0] == ",".join(FIXED + ["x1", "y1", "psi_rad1"])
        got = rows_of(text)
        total += len(got)
        for scene in read_case_file(p):
            cid = scene.source.case_id
            mine = [r for r in got if float(r["case_id"]) == cid]
            ttp = scene.agents.ids[scene.tracks_to_predict].tolist()
            ego = scene.agents.ids[scene.interesting_agent].tolist()
            assert len(ego) == 1 and ego[0] in ttp  # the ego is written too
            assert sorted({r["track_id"] for r in mine}) == sorted(ttp)
            t10 = int(scene.trajectory.timestamps_ms[9])
            for tid in ttp:
                rr = [r for r in mine if r["track_id"] == tid]
                assert [int(r["frame_id"]) for r in rr] == list(range(11, 41))
                assert [int(r["timestamp_ms"]) for r in rr] == [t10 + 100 * (f - 10)
                                                                for f in range(11, 41)]
                assert {r["track_to_predict"] for r in rr} == {"1"}
                assert {r["interesting_agent"] for r in rr} == {"1" if tid in ego else "0"}
    assert summary["rows"] == total
    assert summary["cases"] == sum(len(read_case_file(p)) for p in obs)


def _same_heading(a, b, atol=6e-10):
    """Headings equal up to a whole turn (+pi and -pi are one heading)."""
    d = np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b))))
    np.testing.assert_allclose(d, 0.0, atol=atol)


def test_case_rows_sorted_modes_headings_and_clean_numbers(val_scenes):
    scene = val_scenes[200]
    from thomas_env.datatypes import Snapshot
    from thomas_env.geometry.yaw import estimate_yaw

    snap = Snapshot.from_scene(scene)
    pred = _cv(snap, n_modes=3, probs=[0.2, 0.5, 0.3])
    rows = case_rows(scene, pred, modes=3, decimals=9)
    got = np.array([[float(c) for c in ln.split(",")[6:]] for ln in rows.lines])
    agents = np.flatnonzero(scene.tracks_to_predict)
    assert got.shape == (agents.size * 30, 9)
    order = [1, 2, 0]  # by decreasing probability
    tr = pred.trajectories[order][:, agents]  # (3, n, T, 2)
    for m in range(3):
        np.testing.assert_allclose(got[:, 3 * m], tr[m, ..., 0].reshape(-1), atol=6e-10)
        np.testing.assert_allclose(got[:, 3 * m + 1], tr[m, ..., 1].reshape(-1), atol=6e-10)
    # no yaw given: the metrics' estimate (current heading and position, dt, 0.5 m/s)
    tr_all = pred.trajectories[order]
    s = scene.current_step
    est = estimate_yaw(tr_all, np.broadcast_to(scene.trajectory.yaw[:, s], (3, scene.num_agents)),
                       np.broadcast_to(np.stack([scene.trajectory.x[:, s],
                                                 scene.trajectory.y[:, s]], -1),
                                       (3, scene.num_agents, 2)), dt=scene.dt, min_speed=0.5)
    _same_heading(got[:, 2], est[0, agents].reshape(-1))
    # yaw given: written as given, wrapped into [-pi, pi) (10 + m rad)
    with_yaw = _cv(snap, n_modes=3, probs=[0.2, 0.5, 0.3], yaw=True)
    gy = np.array([[float(c) for c in ln.split(",")[6:]]
                   for ln in case_rows(scene, with_yaw, modes=3, decimals=9).lines])
    for m, src in enumerate(order):
        assert (np.abs(gy[:, 3 * m + 2]) <= np.pi + 1e-9).all()  # wrapped
        _same_heading(gy[:, 3 * m + 2], np.full(len(gy), 10.0 + src))
    # more modes asked than given: the least probable one repeated; fewer: the best kept
    pad = case_rows(scene, pred, modes=5, decimals=3)
    cells = np.array([ln.split(",")[6:] for ln in pad.lines])
    assert pad.padded and (cells[:, 6:9] == cells[:, 9:12]).all()
    assert (cells[:, 9:12] == cells[:, 12:15]).all()
    cut = case_rows(scene, pred, modes=1, decimals=3)
    assert cut.truncated and [ln.split(",")[6:] for ln in cut.lines] == cells[:, :3].tolist()
    # negative zero and -pi: one string each
    snap1 = Snapshot.from_scene(scene)
    z = _cv(snap1)
    tr0 = np.array(z.trajectories)
    tr0[0, agents[0], :, 0] = -0.0001
    yaw0 = np.zeros(tr0.shape[:3])
    yaw0[0, agents[0]] = -np.pi
    line = case_rows(scene, JointPrediction(tr0, np.ones(1), yaw=yaw0), modes=1,
                     decimals=3).lines[0]
    assert line.split(",")[6] == "0.000" and line.split(",")[8] == "3.142"
    assert header(2) == ",".join(FIXED + ["x1", "y1", "psi_rad1", "x2", "y2", "psi_rad2"])


def test_modes_are_written_by_decreasing_probability(root, tmp_path, capsys, fn_predictor):
    pid = fn_predictor("test-three-modes-v0",
                       lambda s: _cv(s, n_modes=3, probs=[0.2, 0.5, 0.3], shift=2.0), 3)
    out = tmp_path / "s"
    code, stdout, err = _run(capsys, "predict", "-p", pid, "--data", root, "--out", out,
                             "--json", "--no-progress")
    assert code == 0, err
    assert json.loads(stdout)["modes"] == 3 and "divides by 6" in err
    for text in read_members(out).values():
        assert text.splitlines()[0].endswith("x3,y3,psi_rad3")
        for r in rows_of(text)[:60]:
            # mode m is moved by 2 m * m along y: written order 1 (p .5), 2 (p .3), 0 (p .2)
            assert float(r["y2"]) - float(r["y1"]) == pytest.approx(2.0, abs=2e-3)
            assert float(r["y3"]) - float(r["y1"]) == pytest.approx(-2.0, abs=2e-3)


# -- 2. decimals, formats, overwrite, resume ---------------------------------------------------


def test_decimals(root, tmp_path, capsys):
    for d in (0, 5):
        out = tmp_path / f"d{d}.zip"
        code, _, err = _run(capsys, "predict", "-p", "kinematic-ctra-v0", "--data", root,
                            "--out", out, "--decimals", d, "--no-progress")
        assert code == 0, err
        for text in read_members(out).values():
            for line in text.splitlines()[1:20]:
                for cell in line.split(",")[6:]:
                    decimals = len(cell.split(".")[1]) if "." in cell else 0
                    assert decimals == d, cell
                    assert not (cell.startswith("-") and not cell.strip("-0.")), cell
    for bad in (13, -1):
        code, _, err = _run(capsys, "predict", "-p", "kinematic-ctra-v0", "--data", root,
                            "--out", tmp_path / "bad.zip", "--decimals", bad)
        assert code == 2 and "--decimals must be an integer in 0..12" in _one_error_line(err)
        assert not (tmp_path / "bad.zip").exists()
        assert not (tmp_path / "bad.zip.partial").exists()


def test_zip_and_csv_dir_hold_the_same_files(root, tmp_path, capsys):
    z, d = tmp_path / "sub.zip", tmp_path / "subdir"
    assert _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root, "--out", z,
                "--no-progress")[0] == 0
    assert _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root, "--out", d,
                "--no-progress")[0] == 0
    assert z.is_file() and zipfile.is_zipfile(z) and d.is_dir()
    assert read_members(z) == read_members(d)
    # --format zip onto a name without .zip writes a zip; csv-dir onto a .zip name is refused
    z2 = tmp_path / "archive"
    assert _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root, "--out", z2,
                "--format", "zip", "--no-progress")[0] == 0
    assert zipfile.is_zipfile(z2) and read_members(z2) == read_members(z)
    code, _, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root,
                        "--out", tmp_path / "x.zip", "--format", "csv-dir")
    assert code == 2 and "writes a folder" in _one_error_line(err)
    code, _, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root,
                        "--out", tmp_path / "x.zip", "--format", "tar")
    assert code == 2 and "--format must be one of zip, csv-dir" in _one_error_line(err)


def test_existing_output_needs_force(root, tmp_path, capsys):
    out = tmp_path / "sub.zip"
    out.write_text("keep me")
    code, _, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root,
                        "--out", out)
    assert code == 2 and "already exists; add --force" in _one_error_line(err)
    assert out.read_text() == "keep me" and "predicting" not in err
    code, _, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root,
                        "--out", out, "--force", "--no-progress")
    assert code == 0, err
    assert zipfile.is_zipfile(out)
    # a folder holding other files is never replaced
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("x")
    code, _, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root,
                        "--out", d, "--force")
    assert code == 2 and "holds files other than" in _one_error_line(err)
    assert (d / "notes.txt").read_text() == "x"


SLOW_SCRIPT = """
import sys, time
sys.path.insert(0, {repo!r})
from thomas_env.cli import main
from thomas_env.predictor import make_predictor, register_predictor

class Slow:
    supports_condition = False
    num_modes = 6

    def __init__(self, delay=0.0):
        self.inner = make_predictor("kinematic-ctra-v0")
        self.delay = delay

    def predict(self, snap):
        return self.predict_batch([snap])[0]

    def predict_batch(self, snaps):
        time.sleep(self.delay)
        return self.inner.predict_batch(snaps)

register_predictor("test-slow-ctra-v0", entry_point=lambda: Slow(float({delay!r})))
sys.exit(main(sys.argv[1:]))
"""


def _slow(tmp_path, delay):
    script = tmp_path / f"slow_{str(delay).replace('.', '_')}.py"
    script.write_text(textwrap.dedent(SLOW_SCRIPT.format(repo=str(REPO), delay=delay)))
    return [sys.executable, str(script)]


def test_resume_after_sigkill_gives_the_files_of_an_uninterrupted_run(root, tmp_path):
    out = tmp_path / "sub.zip"
    work = tmp_path / "sub.zip.partial"
    args = ["predict", "-p", "test-slow-ctra-v0", "--data", str(root), "--out", str(out),
            "--batch-size", "2", "--no-progress", "--decimals", "4"]
    proc = subprocess.Popen(_slow(tmp_path, 0.4) + args, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while not list(work.glob("*_sub.json")):
            assert proc.poll() is None, proc.communicate()[1].decode()
            assert time.monotonic() < deadline, "no scenario finished in 120 s"
            time.sleep(0.02)
    finally:
        proc.kill()  # SIGKILL: no clean-up runs
        proc.wait()
    done = sorted(p.name for p in work.glob("*_sub.json"))
    assert 1 <= len(done) < 4 and (work / "manifest.json").is_file()
    assert not out.exists()
    fast = _slow(tmp_path, 0.0)
    # without --resume the interrupted run is not touched
    r = subprocess.run(fast + args, capture_output=True, text=True)
    assert r.returncode == 2 and "add --resume to continue it, or --force" in r.stderr
    # other settings: refused
    r = subprocess.run(fast + args[:-1] + ["5", "--resume"], capture_output=True, text=True)
    assert r.returncode == 2 and "other settings (decimals" in r.stderr
    assert sorted(p.name for p in work.glob("*_sub.json")) == done
    r = subprocess.run(fast + args + ["--resume", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["resumed_scenarios"] == len(done) and summary["scenarios"] == 4
    assert not work.exists()
    ref = tmp_path / "ref.zip"
    r = subprocess.run(fast + [a if a != str(out) else str(ref) for a in args],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert read_members(out) == read_members(ref)
    assert out.read_bytes() == ref.read_bytes()


# -- 3. round trips: score on the file reproduces evaluate ------------------------------------


def _compare(ev, overall: dict, conditional=False) -> dict:
    """``score``'s leaderboard numbers equal ``evaluate``'s scene-level ones to 1e-6; returns
    the differences."""
    r = ev.results[0]
    diffs = {}
    for ours, lb in SCENE_METRICS.items():
        mine = float(np.mean(r.values[ours][r.valid[ours]]))
        diffs[ours] = abs(mine - overall[lb])
        assert overall[lb] == pytest.approx(mine, abs=1e-6), ours
    assert overall["cases"] == len(r.case_ids)
    if conditional:
        v = r.valid["EgoCollisionRate"]
        assert overall["EgoCollisionRate"] == pytest.approx(
            float(np.mean(r.values["EgoCollisionRate"][v])), abs=1e-12)
    return diffs


@pytest.mark.parametrize("pid", ["constant-velocity-v0", "kinematic-ctra-v0"])
def test_round_trip_on_the_bundled_val_split(pid, val_scenes, tmp_path, capsys):
    out = tmp_path / "sub.zip"
    code, stdout, err = _run(capsys, "predict", "-p", pid, "--out", out, "--decimals", 9,
                             "--json", "--no-progress")
    assert code == 0, err
    assert json.loads(stdout)["cases"] == len(val_scenes)
    sc = score_submission(out, default_data_dir() / "val")
    ev = evaluate(pid, val_scenes, run=RunOptions(progress=False))
    _compare(ev, sc.overall)


def test_round_trip_thomas_on_a_spread_subset(val_scenes, tmp_path, capsys):
    import torch

    torch.set_num_threads(1)
    root = tmp_path / "v12"
    (root / "val").mkdir(parents=True)
    os.symlink(default_data_dir() / "maps", root / "maps")
    for sc, group in _by_scenario(spread_subset(val_scenes, 48)).items():
        write_case_file(group, root / "val" / f"{sc}_val.csv", kind="val")
    out = tmp_path / "sub.zip"
    code, _, err = _run(capsys, "predict", "-p", "thomas-v0", "--data", root, "--out", out,
                        "--decimals", 9, "--no-progress", "--threads", 1)
    assert code == 0, err
    sc = score_submission(out, root / "val")
    ev = evaluate("thomas-v0", load_scenes(root, split="val"),
                  run=RunOptions(progress=False, threads=1))
    assert ev.results[0].num_modes == 6 and sc.modes == 6
    _compare(ev, sc.overall)


def test_conditional_round_trip_on_the_bundled_val_split(val_scenes, tmp_path, capsys):
    out = tmp_path / "csub"
    code, stdout, err = _run(capsys, "predict", "-p", "kinematic-ctra-v0", "--out", out,
                             "--decimals", 9, "--conditional", "--json", "--no-progress")
    assert code == 0, err
    assert json.loads(stdout)["conditional"] is True
    code, stdout, err = _run(capsys, "score", "--submission", out, "--ground-truth",
                             default_data_dir() / "val", "--conditional", "--json")
    assert code == 0, err
    scored = json.loads(stdout)
    assert scored["conditional"] is True and scored["extra_rows"] == 0
    # the ego of every case was marked by the rule (the ground truth has none) and its
    # rows accepted, not scored
    assert scored["ego_rows"] == 30 * len(val_scenes)
    assert any(n.startswith("conditional:") for n in scored["notes"])
    ev = evaluate("kinematic-ctra-v0", val_scenes, EvaluationConfig(conditional=True),
                  RunOptions(progress=False))
    _compare(ev, scored["overall"], conditional=True)


# -- 4. test splits and the conditional track ------------------------------------------------


def test_conditional_obs_file_reads_as_40_step_scenes(val_scenes, tmp_path):
    marked = [conditional_case(s)[0] for s in val_scenes[148:153]]  # two scenarios' cases
    import dataclasses

    marked = [dataclasses.replace(s, source=dataclasses.replace(s.source, case_id=i + 1))
              for i, s in enumerate(marked)]
    p_obs, p_cond = tmp_path / "A_obs.csv", tmp_path / "B_obs.csv"
    write_case_file(marked, p_obs, kind="obs")
    write_case_file(marked, p_cond, kind="obs_conditional")
    obs_lines = p_obs.read_text().splitlines()
    cond_lines = p_cond.read_text().splitlines()
    extra = [ln for ln in cond_lines if ln not in set(obs_lines)]
    assert [ln for ln in cond_lines if ln in set(obs_lines)] == obs_lines  # obs rows unchanged
    assert len(extra) == 30 * len(marked)  # the egos' frames 11..40
    assert {int(ln.split(",")[2]) for ln in extra} == set(range(11, 41))
    assert {ln.split(",")[-1] for ln in extra} == {"1"}
    short = read_case_file(p_obs)
    back = read_case_file(p_cond)
    assert [s.num_steps for s in short] == [10] * 5 and [s.num_steps for s in back] == [40] * 5
    for s, b in zip(marked, back, strict=True):
        ego = int(np.flatnonzero(b.interesting_agent)[0])
        orig = int(np.flatnonzero(s.interesting_agent)[0])
        assert b.agents.ids[ego] == s.agents.ids[orig]
        after = b.trajectory.valid[:, 10:]
        assert after[ego].all() and not np.delete(after, ego, axis=0).any()
        v = s.trajectory.valid[orig]
        np.testing.assert_array_equal(b.trajectory.valid[ego], v)
        np.testing.assert_allclose(b.trajectory.x[ego, v], s.trajectory.x[orig, v], atol=5e-4)
        np.testing.assert_allclose(b.trajectory.y[ego, v], s.trajectory.y[orig, v], atol=5e-4)
        np.testing.assert_array_equal(b.trajectory.timestamps_ms, s.trajectory.timestamps_ms)
        b.validate()
    # the writer needs one ego with a future
    with pytest.raises(DataError) as e:
        write_case_file(val_scenes[:1], tmp_path / "C_obs.csv", kind="obs_conditional")
    assert e.value.field == "interesting_agent"


HEADER = ("case_id,track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width,"
          "track_to_predict,interesting_agent")


def _obs_rows(last_ego=40, last_other=10):
    rows = []
    for t, ego, last in (("1", 1, last_ego), ("2", 0, last_other)):
        for f in range(1, last + 1):
            rows.append(f"1.0,{t},{f},{f * 100},car,{f:.3f},{t}.000,10.000,0.000,0.000,4.500,"
                        f"1.800,1,{ego}")
    return rows


def test_obs_rows_past_frame_10_only_for_the_interesting_agent(tmp_path):
    p = tmp_path / "S_obs.csv"
    p.write_text("\n".join([HEADER] + _obs_rows()) + "\n")
    (s,) = read_case_file(p)
    assert s.num_steps == 40 and s.trajectory.valid[0].all()
    assert s.trajectory.valid[1].tolist() == [True] * 10 + [False] * 30
    # another agent past frame 10: an error naming the line and the column
    p.write_text("\n".join([HEADER] + _obs_rows(last_other=11)) + "\n")
    with pytest.raises(DataError) as e:
        read_case_file(p)
    assert e.value.field == "frame_id" and e.value.row == 2 + 40 + 10
    assert "frame 11 outside 1..10 of a test case (only the interesting_agent's" in str(e.value)
    from thomas_env.data import LoadReport

    rep = LoadReport()
    (s,) = read_case_file(p, lenient=True, report=rep)
    assert s.agents.ids.tolist() == ["1"] and rep.skipped[0]["element"] == "case 1 track 2"
    # the ego past frame 40
    p.write_text("\n".join([HEADER] + _obs_rows(last_ego=41)) + "\n")
    with pytest.raises(DataError) as e:
        read_case_file(p)
    assert "frame 41 outside 1..40 of the interesting_agent" in str(e.value)


def test_split_names_of_the_test_folders(root):
    test = load_scenes(root, split="test")
    cond = load_scenes(root, split="test_conditional")
    assert {s.num_steps for s in test} == {10} and {s.num_steps for s in cond} == {40}
    assert {s.source.file.split(os.sep)[-2] for s in cond} == {"test_conditional-multi-agent"}
    assert len(load_scenes(root, split="test_conditional-multi-agent")) == len(cond)


def test_conditional_split_submission_gives_the_ego_its_future(root, tmp_path, capsys):
    out = tmp_path / "c.zip"
    code, stdout, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root,
                             "--split", "test_conditional-multi-agent", "--out", out,
                             "--json", "--no-progress")
    assert code == 0, err
    summary = json.loads(stdout)
    assert summary["conditional"] is True  # automatic for this split
    assert "conditional track's split" in err
    members = read_members(out)
    for p in sorted((root / "test_conditional-multi-agent").glob("*_obs.csv")):
        got = rows_of(members[p.name.replace("_obs.csv", "_sub.csv")])
        for scene in read_case_file(p):
            ego = int(np.flatnonzero(scene.interesting_agent)[0])
            tid = scene.agents.ids[ego]
            rr = [r for r in got if float(r["case_id"]) == scene.source.case_id
                  and r["track_id"] == tid]
            assert [int(r["frame_id"]) for r in rr] == list(range(11, 41))
            assert {r["interesting_agent"] for r in rr} == {"1"}
            np.testing.assert_allclose([float(r["x1"]) for r in rr],
                                       scene.trajectory.x[ego, 10:], atol=1e-3)
            np.testing.assert_allclose([float(r["y1"]) for r in rr],
                                       scene.trajectory.y[ego, 10:], atol=1e-3)
            others = scene.agents.ids[scene.tracks_to_predict].tolist()
            assert sorted({r["track_id"] for r in got
                           if float(r["case_id"]) == scene.source.case_id}) == sorted(others)


def test_conditional_needs_a_predictor_that_supports_it(root, tmp_path, capsys, fn_predictor):
    pid = fn_predictor("test-no-condition-v0", lambda s: _cv(s))
    for extra in (["--conditional"], ["--split", "test_conditional"]):
        code, _, err = _run(capsys, "predict", "-p", pid, "--data", root, "--out",
                            tmp_path / "x.zip", *extra)
        line = _one_error_line(err)
        assert code == 2 and "does not support conditional prediction" in line
        assert "constant-velocity-v0" in line and "kinematic-ctra-v0" in line
        assert "predicting" not in err and not (tmp_path / "x.zip.partial").exists()
    # the unconditional test split has no ego futures to give
    code, _, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root,
                        "--split", "test", "--conditional", "--out", tmp_path / "x.zip")
    assert code == 2 and "hold no ego futures" in _one_error_line(err)


# -- 5. bad input --------------------------------------------------------------------------


def test_bad_input_is_one_line_before_the_work(root, tmp_path, capsys):
    def fails(*args):
        code, _, err = _run(capsys, "predict", "-p", "constant-velocity-v0", *args)
        assert code == 2
        assert "predicting" not in err
        return _one_error_line(err)

    out = tmp_path / "sub.zip"
    assert "no folder for split 'nope'" in fails("--data", root, "--split", "nope",
                                                 "--out", out)
    empty = tmp_path / "empty"
    (empty / "maps").mkdir(parents=True)
    (empty / "val").mkdir()
    assert "no case files" in fails("--data", empty, "--out", out)
    assert "no such file or folder" in fails("--data", tmp_path / "missing", "--out", out)
    f = tmp_path / "file"
    f.write_text("x")
    assert "cannot write" in fails("--data", root, "--out", f / "sub.zip")
    assert "unknown predictor" in _one_error_line(
        _run(capsys, "predict", "-p", "nope-v0", "--data", root, "--out", out)[2])
    assert not out.exists() and not (tmp_path / "sub.zip.partial").exists()


def test_scenario_without_a_map_is_predicted_without_lanes(val_scenes, tmp_path, capsys):
    root = make_root(tmp_path / "v12", val_scenes, per_scenario=2, skip_map=("merge-v0",))
    out = tmp_path / "sub.zip"
    code, stdout, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", root,
                             "--out", out, "--json", "--no-progress")
    assert code == 0, err
    assert "warning: no map maps/merge-v0.osm" in err and "without lanes" in err
    assert "merge-v0_sub.csv" in read_members(out)
    assert any("merge-v0" in n for n in json.loads(stdout)["notes"])


def test_split_folder_wins_over_av2_scenarios_further_down(val_scenes, tmp_path):
    # a v1.2 root with Argoverse 2 scenarios further down (as the bundled data once had in
    # real/av2/): the split folder is what the root's split means
    from conftest import AV2_SCENARIO

    root = tmp_path / "root"
    (root / "val").mkdir(parents=True)
    (root / "maps").mkdir()
    write_case_file(val_scenes[:3], root / "val" / "highway-v0_val.csv", kind="val")
    os.makedirs(root / "real" / "av2")
    shutil.copytree(AV2_SCENARIO, root / "real" / "av2" / AV2_SCENARIO.name)
    assert list(root.rglob("scenario_*.parquet"))
    got = load_scenes(root, split="val")
    assert len(got) == 3 and {s.source.format for s in got} == {"interaction"}
    assert len(load_scenes(root / "real")) == 1  # the scenarios alone still load


def test_a_run_that_stops_before_any_scenario_leaves_nothing_to_resume(root, tmp_path,
                                                                        capsys):
    """A bad first case file stopped predict, but its work folder (the manifest alone) stayed:
    the rerun on the fixed file asked for --resume, which then refused (other inputs), so
    only --force worked."""
    data = tmp_path / "v12"
    shutil.copytree(root, data)
    first = sorted((data / "val").glob("*.csv"))[0]
    good = first.read_bytes()
    first.write_bytes(good[: len(good) // 3])  # cut mid-row
    out = tmp_path / "sub.zip"
    args = ["predict", "-p", "constant-velocity-v0", "--data", data, "--out", out,
            "--no-progress"]
    code, _, err = _run(capsys, *args)
    assert code == 2 and "expected" in err
    assert not (tmp_path / "sub.zip.partial").exists()
    first.write_bytes(good)
    code, _, err = _run(capsys, *args)
    assert code == 0, err
    assert out.is_file()


def test_a_submission_without_rows_says_so(tmp_path, capsys):
    """Case files without a track to predict gave a 0-row submission without a word (score
    then refuses it: nothing to score)."""
    import gzip

    src = default_data_dir() / "val" / "merge-v0_val.csv.gz"
    with gzip.open(src, "rt", newline="") as f:
        # frames 1..20 and no track_to_predict column: no vehicle is logged at frame 40
        rows = [r for r in csv.DictReader(f) if int(r["frame_id"]) <= 20][:400]
    cols = [c for c in rows[0] if c not in ("track_to_predict", "interesting_agent")]
    data = tmp_path / "merge-v0_val.csv"
    with open(data, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    code, out, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", data,
                          "--out", tmp_path / "s.zip", "--json", "--no-progress")
    assert code == 0, err
    s = json.loads(out)
    assert s["rows"] == 0 and any("the submission has no rows" in n for n in s["notes"])
    assert "note: the submission has no rows" in err


def test_case_files_beside_maps_and_one_files_split(root, tmp_path, capsys):
    """predict --data on a folder of case files with maps/ beside them said "no folder for
    split 'val'"; on one case file --json gave the file name as the split."""
    side = tmp_path / "side"
    shutil.copytree(root / "maps", side / "maps")
    f = sorted((root / "val").glob("*.csv"))[0]
    shutil.copy(f, side)
    code, out, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", side,
                          "--out", tmp_path / "a.zip", "--json", "--no-progress")
    assert code == 0, err
    assert "no map" not in err and json.loads(out)["rows"] > 0
    code, out, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", side / f.name,
                          "--out", tmp_path / "b.zip", "--json", "--no-progress")
    assert code == 0, err
    assert json.loads(out)["split"] == "val"


def test_track_files_and_av2_scenarios_are_named_as_such(tmp_path, capsys, interaction_tracks,
                                                         av2_scenario_dir):
    """predict on a track file warned about a wrong map, then failed on a missing case_id
    column; on Argoverse 2 scenarios it said "no folder for split 'val'"."""
    trk = tmp_path / "trk"
    trk.mkdir()
    shutil.copy(interaction_tracks, trk)
    for data, say in ((trk, "recorded track files, not case files"),
                      (trk / interaction_tracks.name, "a recorded track file, not a case file"),
                      (av2_scenario_dir, "Argoverse 2 scenarios")):
        code, _, err = _run(capsys, "predict", "-p", "constant-velocity-v0", "--data", data,
                            "--out", tmp_path / "s.zip")
        assert code == 2 and say in err and "warning" not in err
