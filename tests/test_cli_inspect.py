"""``thomas-env inspect``: the acceptance lines, the table, --json, --lenient, errors."""

from __future__ import annotations

import json

import pytest

from thomas_env.cli import main


def run_json(capsys, *args):
    code = main(["inspect", *args, "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1  # exactly one JSON object on stdout
    return json.loads(lines[0]), err


def test_acceptance_interaction_track_file(capsys, interaction_tracks, interaction_map):
    d, _ = run_json(capsys, str(interaction_tracks), "--map", str(interaction_map))
    for key in ("format", "cases", "agents", "rows_read", "rows_loaded", "lanelets", "skipped"):
        assert key in d
    assert d["format"] == "interaction-tracks"
    assert d["rows_read"] == 170 and d["rows_loaded"] == 170
    assert d["lanelets"] == 2
    assert d["cases"] == 7 and d["agents"] == 11 and d["agents_by_type"] == {"car": 11}
    assert d["skipped"] == []


def test_acceptance_av2_scenario(capsys, av2_scenario_dir):
    pytest.importorskip("thomas_env.data.av2", reason="AV2 reader not in this checkout")
    d, _ = run_json(capsys, str(av2_scenario_dir))
    assert d["format"] == "av2"
    assert d["agents"] == 58
    assert d["rows_read"] == 2434 and d["rows_loaded"] == 2434
    assert d["cases"] == 1


def test_table_output(capsys, interaction_tracks, interaction_map):
    code = main(["inspect", str(interaction_tracks), "--map", str(interaction_map)])
    out, _ = capsys.readouterr()
    assert code == 0
    for label in ("files", "scenarios", "cases", "agents by type", "rows read", "rows loaded",
                  "lanelets", "skipped"):
        assert label in out
    assert "170" in out and "TestScenarioForScripts" in out


def test_lenient_lists_skips_and_warns_on_stderr(tmp_path, capsys):
    header = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"
    rows = [f"{t},{f},{f * 100},car,{f},{t},10,0,0,4,2" for t in (1, 2) for f in range(1, 61)]
    rows[70] = rows[70].replace(",10,0,0,", ",fast,0,0,")  # track 2, line 72
    p = tmp_path / "Scn_vehicle_tracks_000.csv"
    p.write_text("\n".join([header, *rows]) + "\n")
    assert main(["inspect", str(p), "--json"]) == 2
    capsys.readouterr()
    d, err = run_json(capsys, str(p), "--lenient")
    assert d["rows_read"] == 120 and d["rows_loaded"] == 60
    assert d["skipped"] == [{"element": "track 2", "file": str(p),
                             "reason": "line 72, vx: not a number: 'fast'", "row": 72,
                             "field": "vx"}]
    assert "warning:" in err and "track 2" in err


def test_map_only_and_split(tmp_path, capsys, interaction_map):
    d, _ = run_json(capsys, str(interaction_map))
    assert d["format"] == "lanelet2" and d["lanelets"] == 2 and d["cases"] == 0


def test_unknown_type_is_one_line_exit_2(tmp_path, capsys):
    p = tmp_path / "x.bin"
    p.write_bytes(b"\0\1")
    assert main(["inspect", str(p), "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and "unknown file type" in err


def test_no_path_inspects_the_bundled_data(tmp_path, capsys, monkeypatch):
    import scenarios
    from thomas_env.data.interaction import write_case_file
    from thomas_env.testing.synthetic import synthetic_scene

    root = tmp_path / "bundled"
    (root / "val").mkdir(parents=True)
    (root / "maps").mkdir()
    write_case_file([synthetic_scene(seed=1)], root / "val" / "Synth_val.csv", kind="val")
    monkeypatch.setattr(scenarios, "default_data_dir", lambda: root, raising=False)
    d, err = run_json(capsys)
    assert d["cases"] == 1 and d["format"] == "interaction"
    assert "no map" in err  # the missing map is a warning, not a silent empty graph
