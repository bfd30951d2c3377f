"""The mode-shuffle diagnostic (:class:`thomas_env.evaluation.diagnostics.ShuffledModes`)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from thomas_env.cli import main
from thomas_env.datatypes import JointPrediction, Snapshot
from thomas_env.evaluation import RunOptions, evaluate
from thomas_env.evaluation.diagnostics import ShuffledModes, error_bands
from thomas_env.predictor import Predictor
from thomas_env.testing import synthetic_scene

L = 6


class Coordinated(Predictor):
    """Mode l shifts every agent by the same offset l * 3 m sideways: only mode 0 is right for
    all agents at once, so SMR is 0 and any shuffle that breaks the pairing raises it."""

    name = "coordinated"
    num_modes = L

    def __init__(self, scenes):
        self.futures = {s.scene_id: s.trajectory.xy[:, s.current_step + 1:
                                                       s.current_step + 31] for s in scenes}

    def predict(self, snap: Snapshot) -> JointPrediction:
        fut = self.futures[snap.scene_id]
        off = np.zeros((L, 1, 1, 2))
        off[:, 0, 0, 1] = 3.0 * np.arange(L)
        return JointPrediction(trajectories=fut[None] + off,
                               probabilities=np.full(L, 1.0 / L))


@pytest.fixture(scope="module")
def scenes():
    return [synthetic_scene(num_agents=5, seed=i, late_entry=False) for i in range(6)]


def test_shuffle_keeps_marginals_and_breaks_pairing(scenes):
    pred = Coordinated(scenes)
    res = evaluate([pred, ShuffledModes(pred, seed=0)], scenes, run=RunOptions(progress=False))
    a, b = res.results
    assert b.predictor == "coordinated[modes shuffled]"
    for name in ("minADE", "minFDE", "MR"):  # each agent keeps its set of modes
        assert b.mean(name) == pytest.approx(a.mean(name), abs=1e-12)
    assert a.mean("SMR") == 0.0
    assert b.mean("SMR") > 0.3  # 5 agents rarely all draw mode 0 in the same slot


def test_shuffle_is_a_per_agent_permutation_and_deterministic(scenes):
    pred = Coordinated(scenes)
    snap = Snapshot.from_scene(scenes[0])
    orig = pred.predict(snap)
    one = ShuffledModes(pred, seed=3).predict(snap)
    batch = ShuffledModes(pred, seed=3).predict_batch([Snapshot.from_scene(s) for s in scenes])
    np.testing.assert_array_equal(one.trajectories, batch[0].trajectories)  # batching-free
    for a in range(snap.num_agents):
        got = sorted(one.trajectories[:, a, 0, 1].tolist())
        assert got == pytest.approx(sorted(orig.trajectories[:, a, 0, 1].tolist()))
    other = ShuffledModes(pred, seed=4).predict(snap)
    assert not np.array_equal(one.trajectories, other.trajectories)


def test_evaluate_shuffle_modes_adds_a_row_per_predictor(capsys):
    code = main(["evaluate", "-p", "kinematic-ctra-v0", "--shuffle-modes", "--max-cases", "3",
                 "--json", "--no-progress"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    rows = {r["predictor"]: r for r in out["results"]}
    assert set(rows) == {"kinematic-ctra-v0", "kinematic-ctra-v0[modes shuffled]"}
    assert rows["kinematic-ctra-v0[modes shuffled]"]["minFDE"] == pytest.approx(
        rows["kinematic-ctra-v0"]["minFDE"])


# ------------------------------------------------------------------------------------------
# standing_motion: how far a predictor moves agents that stood still in their history


class _Shift(Predictor):
    """Every mode moves every agent ``metres`` along x from its last position; the most
    probable mode (index 1) by ``metres``, the others not at all."""

    num_modes = 2

    def __init__(self, metres: float) -> None:
        self.metres = metres
        self.name = f"shift-{metres}"

    def predict(self, snapshot: Snapshot) -> JointPrediction:
        h = snapshot.history
        last = np.stack([h.x[:, -1], h.y[:, -1]], axis=1)
        tr = np.repeat(last[None, :, None, :], 30, axis=2).repeat(2, axis=0)
        tr[1, :, :, 0] += self.metres
        return JointPrediction(trajectories=tr, probabilities=np.array([0.3, 0.7]))


def test_standing_motion_counts_the_standing_agents_the_top_mode_moves():
    from thomas_env.data.windows import real_check_scenes
    from thomas_env.evaluation.diagnostics import standing_motion

    scenes = real_check_scenes()
    still = standing_motion(_Shift(0.0), scenes)
    far = standing_motion(_Shift(2.5), scenes)
    near = standing_motion(_Shift(0.5), scenes)
    assert still["agents"] == far["agents"] == near["agents"] > 10  # the real windows' queue
    assert still["moved_share"] == 0.0 and still["mean_m"] == pytest.approx(0.0)
    assert far["moved_share"] == 1.0 and far["mean_m"] == pytest.approx(2.5)
    assert near["moved_share"] == 0.0
    # a wider standing radius takes in more agents
    assert standing_motion(_Shift(0.0), scenes, still=0.5)["agents"] > still["agents"]
    assert standing_motion(_Shift(0.0), scenes[:0]) == {"agents": 0, "mean_m": None,
                                                        "moved_share": None}


def test_real_check_reports_standing_motion():
    from thomas_env.evaluation.benchmark import run_real_check

    rep = run_real_check(["constant-velocity-v0", _Shift(3.0)])
    rows = {r["predictor"]: r for r in rep["results"]}
    assert rows["constant-velocity-v0"]["standing_agents"] > 10
    assert rows["constant-velocity-v0"]["standing_moved_share"] == 0.0
    assert rows["shift-3.0"]["standing_moved_share"] == 1.0
    from thomas_env.evaluation.tables import real_check_markdown

    md = real_check_markdown({"real_check": rep, "results": []})
    assert "| shift-3.0 |" in md and "100.0 % of" in md


class _Counting(_Shift):
    """:class:`_Shift` that counts the snapshots it is asked to predict."""

    def __init__(self, metres: float) -> None:
        super().__init__(metres)
        self.name = f"count-{metres}"
        self.snapshots = 0

    def predict_batch(self, snapshots):
        self.snapshots += len(snapshots)
        return super().predict_batch(snapshots)


def test_real_check_predicts_each_window_once_and_scores_what_it_diagnoses():
    """The diagnostics reuse the scoring pass's predictions: one prediction per window (they
    predicted every window a second time before), the same figures as predicting again."""
    from thomas_env.data.windows import real_check_scenes
    from thomas_env.evaluation.benchmark import run_real_check
    from thomas_env.evaluation.diagnostics import error_bands, standing_motion

    counting = _Counting(3.0)
    rep = run_real_check([counting])
    scenes = real_check_scenes()
    assert counting.snapshots == len(scenes) == rep["cases"]
    (row,) = rep["results"]
    assert row["standing_moved_share"] == standing_motion(_Shift(3.0), scenes)["moved_share"]
    assert row["bands"] == error_bands(_Shift(3.0), scenes)


def test_realistic_weights_keep_standing_agents_standing():
    """On the real windows the bundled-data THOMAS moves nearly every standing agent (it never
    saw one); the weights trained on the realistic set move none of them more than 1 m."""
    from thomas_env.data.windows import real_check_scenes
    from thomas_env.evaluation.diagnostics import standing_motion
    from thomas_env.predictor import make_predictor

    scenes = real_check_scenes()
    shipped = standing_motion(make_predictor("thomas-v0"), scenes)
    assert shipped["moved_share"] > 0.9
    for pid in ("thomas-realistic-v0", "thomas-realistic-v1"):
        realistic = standing_motion(make_predictor(pid), scenes)
        assert shipped["agents"] == realistic["agents"] > 10
        assert realistic["moved_share"] == 0.0 and realistic["mean_m"] < 1.0, pid


def test_map_crop_weights_keep_off_map_agents_on_their_motion():
    """The real scenario's log map stops short of some of its traffic: thomas-realistic-v0 puts
    those agents' goals on the far lanes (minFDE 17 m), thomas-realistic-v1, trained with the
    map crop, stays near their logged motion (about 2 m)."""
    from thomas_env.data.windows import real_check_scenes
    from thomas_env.predictor import make_predictor

    scenes = real_check_scenes()

    def off_map(pid: str) -> dict:
        return error_bands(make_predictor(pid), scenes)["lane_distance"][-1]

    v0, v1 = off_map("thomas-realistic-v0"), off_map("thomas-realistic-v1")
    assert v0["low"] == 15.0 and v0["agents"] == v1["agents"] >= 3
    assert v0["minFDE"] > 10.0 and v1["minFDE"] < 5.0


# ------------------------------------------------------------------------------------------
# error_bands: minFDE by speed and by distance from the lane graph


class _Oracle(Predictor):
    """Mode 0 (most probable) is the logged future plus ``offset`` metres along x."""

    num_modes = 2

    def __init__(self, scenes, offset: float = 0.0) -> None:
        self.futures = {s.scene_id: (s.trajectory.x, s.trajectory.y) for s in scenes}
        self.offset = offset
        self.name = f"oracle+{offset}"

    def predict(self, snapshot: Snapshot) -> JointPrediction:
        x, y = self.futures[snapshot.scene_id]
        t = slice(snapshot.step + 1, snapshot.step + 1 + snapshot.future_steps)
        tr = np.stack([x[:, t], y[:, t]], -1)[None].repeat(2, 0).astype(np.float64)
        tr[0, ..., 0] += self.offset
        tr[1, ..., 0] += 50.0
        return JointPrediction(trajectories=tr, probabilities=np.array([0.8, 0.2]))


def test_lane_distance_is_the_distance_to_the_nearest_centerline_segment():
    from thomas_env.evaluation.diagnostics import lane_distance

    lanes = synthetic_scene(num_agents=2, seed=0).lanes
    c = np.concatenate([c for c in lanes.centerlines if len(c) >= 2])
    # points on the centerlines are at distance 0, whatever the point spacing
    mid = (lanes.centerlines[0][:-1] + lanes.centerlines[0][1:]) / 2
    assert np.allclose(lane_distance(lanes, mid), 0.0, atol=1e-9)
    far = c.max(0) + np.array([0.0, 100.0])
    assert lane_distance(lanes, far[None])[0] >= 100.0 - 1e-9
    assert lane_distance(lanes, np.zeros((0, 2))).shape == (0,)


def test_error_bands_put_every_scored_agent_in_one_band_with_its_error():
    from thomas_env.data.windows import real_check_scenes

    scenes = real_check_scenes()
    exact = error_bands(_Oracle(scenes), scenes)
    off = error_bands(_Oracle(scenes, 2.0), scenes)
    top1 = error_bands(_Oracle(scenes, 2.0), scenes, k=1)
    assert exact["agents"] == off["agents"] > 50
    for r in (exact, off):
        for key in ("speed", "lane_distance"):
            assert sum(b["agents"] for b in r[key]) == r["agents"]
    assert exact["minFDE"] == pytest.approx(0.0, abs=1e-6)
    assert off["minFDE"] == pytest.approx(2.0) and top1["minFDE"] == pytest.approx(2.0)
    # the real windows hold standing agents and agents off the cropped AV2 map
    assert exact["speed"][0]["agents"] > 20 and exact["lane_distance"][-1]["agents"] > 0
    assert exact["speed"][-1]["high"] is None
    # progress bands: the agents at 1 m/s or faster, by logged distance over distance at speed
    for r in (exact, off):
        assert sum(b["agents"] for b in r["progress"]) == sum(
            b["agents"] for b in r["speed"][1:]) - _slow_movers(scenes)
    assert [b["low"] for b in exact["progress"]] == [0.0, 0.8, 1.2]
    assert exact["progress"][0]["agents"] > 10  # the real windows' cars brake for a queue
    assert off["progress"][0]["minFDE"] == pytest.approx(2.0)
    # predictions given are used instead of predicting again
    p = _Oracle(scenes, 1.0)
    preds = [p.predict(Snapshot.from_scene(s)) for s in scenes]
    assert error_bands(None, scenes, predictions=preds)["minFDE"] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        error_bands(None, scenes, predictions=preds[:2])


def _slow_movers(scenes) -> int:
    """Banded agents at 0.5 to 1 m/s (in a speed band above the first, in no progress band)."""
    n = 0
    for sc in scenes:
        snap = Snapshot.from_scene(sc)
        h, t_end = snap.history, snap.step + snap.future_steps
        ok = np.asarray(snap.tracks_to_predict, bool) & h.valid[:, -1] & sc.trajectory.valid[
            :, t_end]
        v = np.hypot(h.vx[:, -1], h.vy[:, -1])
        n += int((ok & (v >= 0.5) & (v < 1.0)).sum())
    return n


def test_progress_is_logged_distance_over_distance_at_current_speed():

    scene = synthetic_scene(num_agents=3, num_steps=60, seed=0, late_entry=False)
    snap = Snapshot.from_scene(scene)
    b = error_bands(_Oracle([scene]), [scene])
    h, t_end = snap.history, snap.step + snap.future_steps
    tr = scene.trajectory
    want = []
    for a in np.flatnonzero(np.asarray(snap.tracks_to_predict, bool) & h.valid[:, -1]):
        v = np.hypot(h.vx[a, -1], h.vy[a, -1])
        if v >= 1.0:
            d = np.hypot(tr.x[a, t_end] - h.x[a, -1], tr.y[a, t_end] - h.y[a, -1])
            want.append(d / (v * snap.future_steps * scene.dt))
    want = np.asarray(want)
    got = [bd["agents"] for bd in b["progress"]]
    assert got == [int((want < 0.8).sum()), int(((want >= 0.8) & (want < 1.2)).sum()),
                   int((want >= 1.2).sum())]
    assert sum(got) > 0


def test_real_check_and_evaluate_report_bands(capsys):
    from thomas_env.evaluation.benchmark import run_real_check

    rep = run_real_check(["kinematic-ctra-v0"])
    b = rep["results"][0]["bands"]
    assert b["agents"] > 50 and len(b["speed"]) == 4 and len(b["lane_distance"]) == 4
    assert len(b["progress"]) == 3
    assert main(["evaluate", "-p", "constant-velocity-v0", "--max-cases", "4", "--bands",
                 "--json", "--no-progress"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["bands"]["constant-velocity-v0"]["agents"] > 0


def test_evaluate_bands_reuse_the_scored_predictions(capsys):
    """evaluate --bands predicts each case once (the bands used to predict every case a second
    time) and gives the bands of predicting again."""
    import thomas_env
    from thomas_env.data import select_scenes
    from thomas_env.evaluation.diagnostics import error_bands

    counting = _Counting(3.0)
    thomas_env.register_predictor("count-bands-v0", entry_point=lambda: counting,
                                  override=True)
    assert main(["evaluate", "-p", "count-bands-v0", "--max-cases", "6", "--bands", "--json",
                 "--no-progress"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert counting.snapshots == 6
    want = error_bands(_Shift(3.0), select_scenes(split="val", max_cases=6))
    (name,) = got["bands"]
    assert got["bands"][name] == json.loads(json.dumps(want))


def test_miss_groups_are_smr_s_misses_split_by_group():
    """miss_groups counts the misses SMR takes: its SMR equals the metric's; the groups cover
    every scored agent; the standing group is standing_motion's; every-mode misses are a
    subset of the best mode's; the real check reports it per predictor."""
    from thomas_env.data.windows import real_check_scenes
    from thomas_env.evaluation import EvaluationConfig, RunOptions, evaluate
    from thomas_env.evaluation.benchmark import run_real_check
    from thomas_env.evaluation.diagnostics import MISS_GROUPS, miss_groups, standing_motion
    from thomas_env.predictor import make_predictor

    scenes = real_check_scenes()
    rep = run_real_check(["constant-velocity-v0", "kinematic-ctra-v0"])
    for row in rep["results"]:
        got = row["misses"]
        p = make_predictor(row["predictor"])
        assert got == miss_groups(p, scenes)
        assert got["SMR"] == pytest.approx(row["SMR"], abs=1e-12)
        assert tuple(got["groups"]) == MISS_GROUPS
        assert sum(g["agents"] for g in got["groups"].values()) == got["agents"] > 50
        assert got["groups"]["standing"]["agents"] == standing_motion(p, scenes)["agents"]
        for g in got["groups"].values():
            assert 0 <= g["all_modes_missed"] <= g["best_mode_missed"] <= g["agents"]
    cv, ctra = (r["misses"]["groups"] for r in rep["results"])
    # one mode: the best mode is the only one, so its misses are every mode's
    assert all(g["best_mode_missed"] == g["all_modes_missed"] for g in cv.values())
    # CTRA's braking / accelerating modes reach moving agents that constant velocity misses
    assert ctra["moving"]["all_modes_missed"] < cv["moving"]["all_modes_missed"]
    # a prediction that moves every agent 3 m in its only mode misses every standing agent
    far = miss_groups(_Moved(3.0), scenes)
    assert far["groups"]["standing"]["best_mode_missed"] == far["groups"]["standing"]["agents"]
    res = evaluate([_Moved(3.0)], scenes, EvaluationConfig(), RunOptions(progress=False))
    assert far["SMR"] == pytest.approx(res.rows()[0]["SMR"], abs=1e-12)
    assert miss_groups(_Moved(3.0), scenes[:0]) == {
        "cases": 0, "agents": 0, "SMR": None,
        "groups": {g: {"agents": 0, "best_mode_missed": 0, "all_modes_missed": 0}
                   for g in MISS_GROUPS}}


class _Moved(Predictor):
    """One mode: every agent ``metres`` along +x from its last position, at every step."""

    num_modes = 1

    def __init__(self, metres: float) -> None:
        self.metres = metres
        self.name = f"moved-{metres}"

    def predict(self, snapshot: Snapshot) -> JointPrediction:
        h = snapshot.history
        last = np.stack([h.x[:, -1], h.y[:, -1]], axis=1)
        tr = np.repeat(last[None, :, None, :], 30, axis=2)
        tr[0, :, :, 0] += self.metres
        return JointPrediction(trajectories=tr, probabilities=np.array([1.0]))
