"""``--lenient`` on the commands that load scenes to score them (evaluate, simulate, seeds):
a bad track is skipped and counted on stderr instead of stopping the run."""

from __future__ import annotations

import json

from thomas_env.cli import main


def _track_file_with_a_bad_cell(tmp_path):
    header = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"
    rows = [f"{t},{f},{f * 100},car,{f},{4 * t},10,0,0,4,2" for t in (1, 2) for f in range(1, 61)]
    rows[70] = rows[70].replace(",10,0,0,", ",fast,0,0,")  # track 2, line 72
    p = tmp_path / "Scn_vehicle_tracks_000.csv"
    p.write_text("\n".join([header, *rows]) + "\n")
    return p


def test_evaluate_lenient_skips_the_bad_track_and_says_so(tmp_path, capsys):
    p = _track_file_with_a_bad_cell(tmp_path)
    args = ["evaluate", "-p", "constant-velocity-v0", "--data", str(p), "--json",
            "--no-progress"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "row 72, field vx: not a number: 'fast' (--lenient skips bad tracks and map " \
           "elements)" in err
    assert main([*args, "--lenient"]) == 0
    out, err = capsys.readouterr()
    res = json.loads(out)
    assert res["results"][0]["cases"] == 3  # the 6 s of track 1, cut into 4 s cases
    assert "--lenient: skipped 1 bad track(s) / map element(s): track 2 of " \
           "Scn_vehicle_tracks_000.csv: line 72, vx: not a number: 'fast'" in err


def test_simulate_and_seeds_take_lenient(tmp_path, capsys):
    p = _track_file_with_a_bad_cell(tmp_path)
    assert main(["simulate", "--data", str(p), "--background", "log", "--json"]) == 2
    capsys.readouterr()
    assert main(["simulate", "--data", str(p), "--background", "log", "--json",
                 "--lenient"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out) and "--lenient: skipped 1" in err
    assert main(["seeds", "constant-velocity-v0", "--data", str(p), "--no-bundled",
                 "--no-real", "--lenient", "--json", "--no-progress"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out) and "--lenient: skipped 1" in err
