"""``thomas-env score``: INTERPRET submission reading and scoring, on files built in tmp_path."""

from __future__ import annotations

import csv
import io
import json
import zipfile
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest

from thomas_env.errors import SubmissionError
from thomas_env.evaluation.submission import (
    LEADERBOARD,
    format_score,
    read_submission,
    score_submission,
)

SCENARIO = "DR_TEST_Merge"
GT_COLUMNS = ["case_id", "track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y", "vx",
              "vy", "psi_rad", "length", "width", "track_to_predict", "interesting_agent"]
SUB_FIXED = ["case_id", "track_id", "frame_id", "timestamp_ms", "track_to_predict",
             "interesting_agent"]
NUM_CASES = 4
# track id, lateral offset [m], speed [m/s], scored, ego, type
AGENTS = [
    ("1", 0.0, 8.0, True, True, "car"),  # the ego
    ("2", 4.0, 10.0, True, False, "car"),
    ("3", 8.0, 6.0, True, False, "car"),
    ("4", 12.0, 9.0, False, False, "car"),
    ("P5", 20.0, 1.2, False, False, "pedestrian/bicycle"),
]


def _case_state(case: int):
    """{track: (xy (40, 2), yaw, speed)}: straight drives, the case rotated by 0.3 * case rad."""
    th = 0.3 * case
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    t = np.arange(40) * 0.1
    out = {}
    for tid, off, v, *_ in AGENTS:
        local = np.stack([-20.0 + 5.0 * case + v * t, np.full(40, off)], -1)
        out[tid] = (local @ rot.T + np.array([1000.0, 950.0]), th, v)
    return out


def write_gt(path, name=f"{SCENARIO}_gt.csv", cases=NUM_CASES):
    path.mkdir(parents=True, exist_ok=True)
    with open(path / name, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(GT_COLUMNS)
        for c in range(1, cases + 1):
            st = _case_state(c)
            for tid, _, _, scored, ego, typ in AGENTS:
                xy, yaw, v = st[tid]
                ped = typ.startswith("pedestrian")
                for fr in range(1, 41):
                    x, y = xy[fr - 1]
                    w.writerow([
                        f"{c}.0", tid, fr, fr * 100, typ, f"{x:.3f}", f"{y:.3f}",
                        f"{v * np.cos(yaw):.3f}", f"{v * np.sin(yaw):.3f}",
                        "" if ped else f"{yaw:.3f}", "" if ped else "4.5",
                        "" if ped else "1.8", int(scored), int(ego),
                    ])
    return path


def sub_rows(cases=NUM_CASES, modes=6, shift=None, include_ego=True, drop=None):
    """Submission rows built from the ground truth; ``shift(case, track, mode) -> (dlon, dlat)``
    moves a prediction in the agent's heading frame; ``drop(case, track, frame)`` removes rows."""
    rows = []
    for c in range(1, cases + 1):
        st = _case_state(c)
        for tid, _, _, scored, ego, _ in AGENTS:
            if not scored or (ego and not include_ego):
                continue
            xy, yaw, _ = st[tid]
            u = np.array([np.cos(yaw), np.sin(yaw)])
            n = np.array([-np.sin(yaw), np.cos(yaw)])
            for fr in range(11, 41):
                if drop is not None and drop(c, tid, fr):
                    continue
                row = {"case_id": f"{c}.0", "track_id": tid, "frame_id": fr,
                       "timestamp_ms": fr * 100, "track_to_predict": 1,
                       "interesting_agent": int(ego)}
                for m in range(1, modes + 1):
                    dlon, dlat = shift(c, tid, m) if shift is not None else (0.0, 0.0)
                    p = xy[fr - 1] + dlon * u + dlat * n
                    row[f"x{m}"], row[f"y{m}"] = f"{p[0]:.3f}", f"{p[1]:.3f}"
                    row[f"psi_rad{m}"] = f"{yaw:.3f}"
                rows.append(row)
    return rows


def write_sub(path, rows, columns=None, name=f"{SCENARIO}_sub.csv"):
    path.mkdir(parents=True, exist_ok=True)
    if columns is None:
        columns = list(rows[0].keys())
    with open(path / name, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    return path


def cli(*args):
    from thomas_env.cli import main

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main(list(args))
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture
def gt(tmp_path):
    return write_gt(tmp_path / "gt")


# ------------------------------------------------------------------ acceptance


def test_ground_truth_submission_scores_zero(tmp_path, gt):
    sub = write_sub(tmp_path / "sub", sub_rows())
    rc, out, err = cli("score", "--submission", str(sub), "--ground-truth", str(gt), "--json")
    assert rc == 0, err
    res = json.loads(out)  # exactly one JSON object on stdout
    overall = res["overall"]
    assert set(overall) == set(LEADERBOARD.values()) | {"cases"}
    assert overall["cases"] == NUM_CASES
    for key in ("minJointADE", "minJointFDE", "minJointMR", "ConsistentMinJointMR",
                "CrossCollisionRate", "EgoCollisionRate"):
        assert overall[key] == pytest.approx(0.0, abs=1e-3), key
    assert res["per_scenario"][SCENARIO]["cases"] == NUM_CASES
    assert res["ego_rows"] == NUM_CASES * 30 and res["extra_rows"] == 0
    assert res["modes"] == 6 and res["kernel"] == "circles"


@pytest.mark.parametrize(("dlat", "missed"), [(1.1, True), (0.9, False)])
def test_lateral_shift_makes_exactly_that_agent_a_miss(tmp_path, gt, dlat, missed):
    # shift track 3 of case 2 sideways (in its heading frame) in every mode
    def shift(c, tid, m):
        return (0.0, dlat) if (c, tid) == (2, "3") else (0.0, 0.0)

    sub = write_sub(tmp_path / "sub", sub_rows(shift=shift))
    res = score_submission(sub, gt)
    scored_per_case = 2  # tracks 2 and 3 (the ego is excluded)
    expected = (1.0 / scored_per_case) / NUM_CASES if missed else 0.0
    assert res.overall["minJointMR"] == pytest.approx(expected)
    assert res.marginal["MR"] == pytest.approx(expected)
    assert res.overall["ConsistentMinJointMR"] == pytest.approx(expected)
    assert res.overall["minJointFDE"] == pytest.approx(dlat / scored_per_case / NUM_CASES,
                                                       abs=2e-3)


def test_text_output_and_column_order_zip_and_extra_columns(tmp_path, gt):
    rows = sub_rows()
    for r in rows:
        r["comment"] = "x"
    cols = list(rows[0].keys())
    rng = np.random.default_rng(0)
    rng.shuffle(cols)
    sub = write_sub(tmp_path / "sub", rows, columns=cols)
    z = tmp_path / "sub.zip"
    with zipfile.ZipFile(z, "w") as zf:
        zf.write(sub / f"{SCENARIO}_sub.csv", f"submission/{SCENARIO}_sub.csv")
    a = score_submission(sub, gt)
    b = score_submission(z, gt)
    c = score_submission(sub / f"{SCENARIO}_sub.csv", gt)
    assert a.overall == b.overall == c.overall
    rc, out, _ = cli("score", "--submission", str(z), "--ground-truth", str(gt))
    assert rc == 0
    assert "overall" in out and SCENARIO in out and "minJointMR" in out
    assert out.strip() == format_score(b)


def test_fewer_modes_and_cross_collisions(tmp_path, gt):
    # 3 modes; in mode 2 track 3 moves onto track 2's lane (4 m lateral): a cross collision
    def shift(c, tid, m):
        return (0.0, -4.0) if (tid, m) == ("3", 2) else (0.0, 0.0)

    rows = sub_rows(modes=3, shift=shift)
    sub = write_sub(tmp_path / "sub", rows)
    res = score_submission(sub, gt)
    assert res.modes == 3
    assert res.overall["CrossCollisionRate"] == pytest.approx(1 / 3)
    assert res.overall["minJointMR"] == 0.0  # modes 1 and 3 are exact
    assert any("divided by K=3" in n for n in res.notes)
    # --k 1 uses the first mode only
    one = score_submission(sub, gt, k=1)
    assert one.modes == 1 and one.overall["CrossCollisionRate"] == 0.0


def test_ego_collision_rate(tmp_path, gt):
    # every mode of track 2 drives on the ego's logged path (4 m to the right)
    sub = write_sub(tmp_path / "sub", sub_rows(shift=lambda c, t, m: (0.0, -4.0) if t == "2"
                                               else (0.0, 0.0)))
    res = score_submission(sub, gt)
    assert res.overall["EgoCollisionRate"] == 1.0
    assert res.overall["CrossCollisionRate"] == 0.0
    # boxes kernel agrees here and is named
    from thomas_env.metrics import MetricConfig

    res = score_submission(sub, gt, config=MetricConfig(collision="boxes"))
    assert res.kernel == "boxes" and res.overall["EgoCollisionRate"] == 1.0


# ------------------------------------------------------------------ bad input


def test_missing_rows_fail_with_a_list_or_count_as_misses(tmp_path, gt):
    drop = lambda c, t, f: (c == 1 and t == "2" and f >= 38) or (c == 3 and t == "3")  # noqa: E731
    sub = write_sub(tmp_path / "sub", sub_rows(drop=drop))
    with pytest.raises(SubmissionError) as e:
        score_submission(sub, gt)
    msg = str(e.value)
    assert "case 1 track 2 frames 38-40" in msg and "case 3 track 3" in msg
    assert "--allow-missing" in msg
    rc, out, err = cli("score", "--submission", str(sub), "--ground-truth", str(gt), "--json")
    assert rc == 2 and out == ""
    assert err.strip().splitlines()[-1].startswith("error: 2 missing entries")
    res = score_submission(sub, gt, allow_missing=True)
    assert res.missing_agents == 2 and res.missing_count == 2
    assert res.overall["minJointMR"] == pytest.approx((0.5 + 0.5) / NUM_CASES)
    assert any("2 scored agents" in n for n in res.notes)
    rc, out, _ = cli("score", "--submission", str(sub), "--ground-truth", str(gt), "--json",
                     "--allow-missing")
    assert rc == 0 and json.loads(out)["missing_agents"] == 2


def test_missing_cases_list_first_20_and_count(tmp_path):
    gt = write_gt(tmp_path / "gt", cases=30)
    sub = write_sub(tmp_path / "sub", sub_rows(cases=5))
    with pytest.raises(SubmissionError, match=r"25 missing entries .*first 20 of 25") as e:
        score_submission(sub, gt)
    assert "case 6" in str(e.value) and "case 30" not in str(e.value)


def test_extra_rows_are_reported(tmp_path, gt):
    rows = sub_rows()
    extra = dict(rows[0], track_id="4")  # a track that is not scored
    early = dict(rows[-1], frame_id=5)  # a history frame
    unknown = dict(rows[-1], case_id="99.0")
    sub = write_sub(tmp_path / "sub", rows + [extra, early, unknown])
    res = score_submission(sub, gt)
    assert res.extra_rows == 3 and len(res.extra) == 3
    assert res.overall["minJointMR"] == 0.0


def _write_text(path, text, name=f"{SCENARIO}_sub.csv"):
    path.mkdir(parents=True, exist_ok=True)
    (path / name).write_text(text)
    return path


def _sub_text(rows):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


@pytest.mark.parametrize("bad", ["nan", "inf", "abc"])
def test_bad_coordinates_name_file_and_row(tmp_path, gt, bad):
    rows = sub_rows()
    rows[6]["y3"] = bad
    sub = _write_text(tmp_path / "sub", _sub_text(rows))
    with pytest.raises(SubmissionError) as e:
        score_submission(sub, gt)
    assert e.value.row == 8  # header is line 1, rows[6] is line 8
    assert e.value.file.endswith(f"{SCENARIO}_sub.csv")


def test_differing_mode_counts(tmp_path, gt):
    rows = sub_rows(modes=3)
    for c in ("x3", "y3", "psi_rad3"):
        rows[4][c] = ""
    sub = _write_text(tmp_path / "sub", _sub_text(rows))
    with pytest.raises(SubmissionError, match="same number of modes") as e:
        score_submission(sub, gt)
    assert e.value.row == 6
    # a mode with only some of its cells
    rows = sub_rows(modes=3)
    rows[2]["psi_rad2"] = ""
    sub = _write_text(tmp_path / "sub2", _sub_text(rows))
    with pytest.raises(SubmissionError, match="incomplete") as e:
        score_submission(sub, gt)
    assert e.value.row == 4
    # two files with different numbers of modes
    write_gt(gt, name="DR_OTHER_gt.csv")
    sub = write_sub(tmp_path / "sub3", sub_rows(modes=3))
    write_sub(sub, sub_rows(modes=2), name="DR_OTHER_sub.csv")
    with pytest.raises(SubmissionError, match="same number of modes"):
        read_submission(sub)


def test_ground_truth_without_matching_files(tmp_path, gt):
    sub = write_sub(tmp_path / "sub", sub_rows(), name="DR_NOPE_sub.csv")
    with pytest.raises(SubmissionError, match="no ground-truth file for scenario DR_NOPE"):
        score_submission(sub, gt)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SubmissionError, match="no ground-truth case files"):
        score_submission(sub, empty)
    with pytest.raises(SubmissionError, match="no \\*_sub.csv files"):
        score_submission(empty, gt)
    # a test split's *_obs files: said so; a whole v1.2 root: asked for its val/ folder
    (empty / "DR_X_obs.csv").write_text("case_id\n")
    with pytest.raises(SubmissionError, match="hold the history only"):
        score_submission(sub, empty)
    root = tmp_path / "root"
    (root / "maps").mkdir(parents=True)
    (root / "val").mkdir()
    with pytest.raises(SubmissionError, match="give its val/ folder"):
        score_submission(sub, root)


def test_duplicate_rows_and_missing_columns(tmp_path, gt):
    rows = sub_rows()
    sub = _write_text(tmp_path / "sub", _sub_text(rows + [rows[3]]))
    with pytest.raises(SubmissionError, match="duplicate row") as e:
        score_submission(sub, gt)
    assert e.value.row == len(rows) + 2
    text = _sub_text(rows).replace("frame_id", "frame", 1)
    sub = _write_text(tmp_path / "sub2", text)
    with pytest.raises(SubmissionError, match="missing columns") as e:
        score_submission(sub, gt)
    assert e.value.row == 1


def test_val_file_without_masks_and_estimated_headings(tmp_path):
    # a plain _val.csv: tracks_to_predict by the reader's rule (vehicles valid at frames 10 and
    # 40: tracks 1-4), no ego; a submission without psi_rad columns
    gt = tmp_path / "gt"
    write_gt(gt, name=f"{SCENARIO}_val.csv")
    text = (gt / f"{SCENARIO}_val.csv").read_text().splitlines()
    keep = [",".join(line.split(",")[:12]) for line in text]
    (gt / f"{SCENARIO}_val.csv").write_text("\n".join(keep) + "\n")
    rows = []
    for c in range(1, NUM_CASES + 1):
        st = _case_state(c)
        for tid in ("1", "2", "3", "4"):
            for fr in range(11, 41):
                x, y = st[tid][0][fr - 1]
                rows.append({"case_id": c, "track_id": tid, "frame_id": fr,
                             "x1": f"{x:.3f}", "y1": f"{y:.3f}"})
    sub = _write_text(tmp_path / "sub", _sub_text(rows))
    res = score_submission(sub, gt)
    assert res.modes == 1 and res.overall["cases"] == NUM_CASES
    assert res.overall["minJointMR"] == 0.0 and res.overall["CrossCollisionRate"] == 0.0
    assert res.overall["EgoCollisionRate"] != res.overall["EgoCollisionRate"]  # NaN: no ego
    assert any("headings estimated" in n for n in res.notes)
    assert json.loads(json.dumps(res.to_dict()))["overall"]["EgoCollisionRate"] is None


def test_one_ground_truth_file_and_nothing_to_score(tmp_path, gt):
    """--ground-truth takes one case file, as predict --data does (it wanted a folder, and said
    so for a missing path too); ground truth without a scored agent is an error, as in
    evaluate (score printed all-null metrics for 0 cases and exit 0)."""
    sub = write_sub(tmp_path / "sub", sub_rows())
    rc, out, err = cli("score", "--submission", str(sub), "--ground-truth",
                       str(gt / f"{SCENARIO}_gt.csv"), "--json")
    assert rc == 0, err
    assert json.loads(out)["overall"]["cases"] == NUM_CASES
    rc, _, err = cli("score", "--submission", str(sub), "--ground-truth", str(tmp_path / "nope"))
    assert rc == 2 and "no such file or folder" in err
    # the same ground truth with no track to predict
    flat = tmp_path / "flat"
    flat.mkdir()
    with open(gt / f"{SCENARIO}_gt.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["track_to_predict"] = "0"
    with open(flat / f"{SCENARIO}_gt.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=GT_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    rc, out, err = cli("score", "--submission", str(sub), "--ground-truth", str(flat),
                       "--allow-missing", "--json")
    assert rc == 2 and "nothing to score" in err and out == ""
