"""Hostile and broken input to the data readers (issue 10): each ends as a one-line DataError
naming the file and the line / element / field (or, with ``lenient``, a report entry), and on
the command line as one ``error: ...`` line with exit code 2, never a traceback."""

from __future__ import annotations

import gzip
import json
import shutil
import tracemalloc
import zlib

import numpy as np
import pytest

from thomas_env.cli import main
from thomas_env.data import LoadReport
from thomas_env.data._csv import MAX_CSV_BYTES, MAX_CSV_BYTES_ENV, check_gzip, read_string_table
from thomas_env.data.av2 import read_av2_map, read_av2_scenario
from thomas_env.data.interaction import (
    CASE_COLUMNS,
    read_case_file,
    read_track_files,
    write_case_file,
)
from thomas_env.data.osm import read_osm, write_osm
from thomas_env.errors import ConfigError, DataError
from thomas_env.testing.synthetic import straight_lanes, synthetic_scene

HEADER = ",".join(CASE_COLUMNS)
TRACK_HEADER = ",".join(CASE_COLUMNS[1:])


def case_rows(tracks=("1", "2"), frames=range(1, 41), case="1.0"):
    """Rows of one good case: line 2 is track 1 frame 1, line 41 track 1 frame 40, ..."""
    return [f"{case},{t},{f},{f * 100},car,{f:.3f},{t}.000,10.000,0.000,0.000,4.500,1.800"
            for t in tracks for f in frames]


def write(tmp_path, rows, name="Bad_train.csv", header=HEADER):
    p = tmp_path / name
    text = "\n".join([header, *rows]) + "\n"
    if name.endswith(".gz"):
        p.write_bytes(gzip.compress(text.encode()))
    else:
        p.write_text(text)
    return p


def with_cell(rows, index, column, value, header=HEADER):
    rows = list(rows)
    cells = rows[index].split(",")
    cells[header.split(",").index(column)] = value
    rows[index] = ",".join(cells)
    return rows


def fails(fn, *args, **kw) -> DataError:
    with pytest.raises(DataError) as e:
        fn(*args, **kw)
    return e.value


def one_line_error(capsys, *argv) -> str:
    """Run the CLI: exit code 2, nothing on stdout, exactly one ``error:`` line on stderr."""
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert out == ""
    lines = [ln for ln in err.splitlines() if not ln.startswith("warning: ")]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err and "Exception ignored" not in err
    return lines[0]


def valid_case_bytes(num_cases: int = 3) -> bytes:
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "S_val.csv"
        write_case_file([synthetic_scene(seed=i) for i in range(num_cases)], p, kind="val")
        return p.read_bytes()


# -- 1. truncated / garbage .csv.gz ----------------------------------------------------------


def _bad_gzips() -> dict[str, bytes]:
    raw = valid_case_bytes()
    gz = gzip.compress(raw, mtime=0)
    rng = np.random.default_rng(0)
    junk = rng.integers(0, 256, 6000, dtype=np.uint8).tobytes()
    flipped = bytearray(gz)
    flipped[len(gz) // 2] ^= 0xFF
    bad_crc = bytearray(gz)
    bad_crc[-6] ^= 0x01  # the CRC32 in the trailer
    return {
        "first-100-bytes": gz[:100],
        "first-half": gz[: len(gz) // 2],
        "random-bytes": junk,
        "gzip-of-binary-garbage": gzip.compress(junk),
        "gzip-of-header-then-garbage": gzip.compress(raw.splitlines(True)[0] + junk),
        "trailing-garbage": gz + b"garbage after the data",
        "flipped-byte": bytes(flipped),
        "bad-crc": bytes(bad_crc),
        "empty-file": b"",
    }


BAD_GZIPS = _bad_gzips()


@pytest.mark.parametrize("kind", sorted(BAD_GZIPS))
def test_broken_csv_gz_is_a_data_error(tmp_path, capsys, kind):
    p = tmp_path / "x_val.csv.gz"
    p.write_bytes(BAD_GZIPS[kind])
    err = fails(read_case_file, p)
    assert err.file == str(p)
    assert "\n" not in str(err)
    msg = one_line_error(capsys, "inspect", str(p))
    assert str(p) in msg
    # the lenient reader refuses a broken file too (there is no row to skip)
    fails(read_case_file, p, lenient=True)


def test_truncated_gzip_names_the_decompressed_line(tmp_path):
    raw = valid_case_bytes()
    gz = gzip.compress(raw)
    p = tmp_path / "x_val.csv.gz"
    p.write_bytes(gz[: len(gz) * 3 // 4])
    err = fails(read_case_file, p)
    assert "truncated" in str(err)
    # the error names the line the data stops in: a line of the decompressed text
    assert isinstance(err.row, int) and 2 <= err.row <= raw.count(b"\n")


def test_broken_track_file_gz(tmp_path, interaction_tracks):
    gz = gzip.compress(interaction_tracks.read_bytes())
    p = tmp_path / "vehicle_tracks_000.csv.gz"
    p.write_bytes(gz[:100])
    assert fails(read_track_files, p).file == str(p)


def test_non_utf8_row_names_its_line_and_prints_nothing_else(tmp_path, capfd):
    rows = case_rows()
    rows[10] = rows[10][:20] + "\xff\xfe" + rows[10][20:]  # line 12, still 12 cells
    p = tmp_path / "Bad_train.csv"
    p.write_bytes(("\n".join([HEADER, *rows]) + "\n").encode("latin-1"))
    err = fails(read_case_file, p)
    assert err.row == 12 and "UTF-8" in str(err)
    # a malformed row that is not UTF-8 either: pyarrow's own "Exception ignored" is silenced
    rows[10] = rows[10] + ",\xff"
    p.write_bytes(("\n".join([HEADER, *rows]) + "\n").encode("latin-1"))
    capfd.readouterr()
    err = fails(read_case_file, p)
    assert err.row == 12
    _, stderr = capfd.readouterr()
    assert "Exception ignored" not in stderr and "Traceback" not in stderr


# -- 2. AV2 map JSON nested 100,000 deep, wrong top-level types ------------------------------

DEEP = 100_000


@pytest.mark.parametrize(
    "body",
    [
        "[" * DEEP + "]" * DEEP,
        '{"a":' * DEEP + "1" + "}" * DEEP,
        '{"lane_segments": ' + "[" * DEEP + "]" * DEEP + "}",
    ],
    ids=["array", "object", "inside-lane-segments"],
)
def test_deeply_nested_av2_map(tmp_path, body):
    p = tmp_path / "log_map_archive_x.json"
    p.write_text(body)
    err = fails(read_av2_map, p)
    assert err.file == str(p) and "nested too deeply" in str(err)


@pytest.mark.parametrize(
    "doc, field, what",
    [
        ([1, 2], "file", "must be a JSON object"),
        ("a string", "file", "must be a JSON object"),
        ({"lane_segments": [1, 2]}, "lane_segments", "must be an object"),
        ({"lane_segments": {"7": [1, 2]}}, "lane_segments", "lane segment must be an object"),
        ({"lane_segments": {"7": {"id": 10**30}}}, "id", "bad lane id"),
        ({"lane_segments": {"7": {"id": float("inf")}}}, "id", "bad lane id"),
        ({"lane_segments": {"7": {"id": 7, "left_lane_boundary": [{"x": 10**400, "y": 0},
                                                                  {"x": 1, "y": 0}]}}},
         "left_lane_boundary", "bad boundary point"),
    ],
)
def test_av2_map_structure_types(tmp_path, doc, field, what):
    p = tmp_path / "log_map_archive_x.json"
    p.write_text(json.dumps(doc))
    err = fails(read_av2_map, p)
    assert err.field == field and what in str(err)


def test_deep_av2_map_through_the_cli(tmp_path, capsys, av2_scenario_dir):
    d = tmp_path / av2_scenario_dir.name
    shutil.copytree(av2_scenario_dir, d)
    (m,) = d.glob("log_map_archive_*.json")
    m.write_text("[" * DEEP + "]" * DEEP)
    fails(read_av2_scenario, d)
    msg = one_line_error(capsys, "inspect", str(d))
    assert str(m) in msg and "nested too deeply" in msg


def av2_scenario(tmp_path, **columns):
    """A 4-row AV2 scenario folder (two tracks, two steps) with ``columns`` replaced."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = {
        "track_id": ["1", "1", "2", "2"],
        "object_type": ["vehicle", "vehicle", "pedestrian", "pedestrian"],
        "object_category": [3, 3, 1, 1],
        "timestep": [0.0, 1.0, 0.0, 1.0],
        "position_x": [0.0, 1.0, 5.0, 5.1],
        "position_y": [0.0, 0.0, 2.0, 2.0],
        "heading": [0.0, 0.0, 0.0, 0.0],
        "velocity_x": [10.0, 10.0, 1.0, 1.0],
        "velocity_y": [0.0, 0.0, 0.0, 0.0],
    }
    table.update(columns)
    d = tmp_path / "scn"
    d.mkdir(exist_ok=True)
    pq.write_table(pa.table(table), d / "scenario_x.parquet")
    (d / "log_map_archive_x.json").write_text('{"lane_segments": {}}')
    return d


@pytest.mark.parametrize(
    "columns, field",
    [({"timestep": [0.0, 1e20, 0.0, 1.0]}, "timestep"),
     ({"timestep": [0.0, 5e8, 0.0, 1.0]}, "timestep"),
     ({"num_timestamps": [10**9] * 4}, "num_timestamps")],
)
def test_av2_steps_are_bounded(tmp_path, columns, field):
    """A huge timestep would be a (tracks x steps) grid of gigabytes (or a wrapped int64)."""
    err = fails(read_av2_scenario, av2_scenario(tmp_path, **columns))
    assert err.field == field and err.row in (0, 1) and "outside" in str(err)
    assert "-9223372036854775808" not in str(err)


def test_av2_states_are_bounded(tmp_path):
    n = 20_000  # 20,000 one-row tracks at step 999: 2 * 10^7 states from 20,000 rows
    d = av2_scenario(
        tmp_path, track_id=[str(i) for i in range(n)], object_type=["vehicle"] * n,
        object_category=[1] * n, timestep=[999.0] * n, position_x=[0.0] * n,
        position_y=[0.0] * n, heading=[0.0] * n, velocity_x=[0.0] * n, velocity_y=[0.0] * n,
    )
    err = fails(read_av2_scenario, d)
    assert "states" in str(err) and err.file.endswith("scenario_x.parquet")


def test_xml_entity_bomb_is_refused(tmp_path):
    """expat refuses the billion laughs: a regression guard for the pure-Python map reader."""
    ents = ['<!ENTITY a "' + "a" * 80 + '">'] + [
        f'<!ENTITY {c} "' + f"&{p};" * 32 + '">' for p, c in zip("abcde", "bcdef", strict=True)]
    p = tmp_path / "lol.osm"
    p.write_text('<?xml version="1.0"?>\n<!DOCTYPE osm [\n' + "\n".join(ents) + "\n]>\n"
                 '<osm version="0.6"><node id="1" lat="0" lon="0"><tag k="x" v="&f;"/></node>'
                 "</osm>\n")
    err = fails(read_osm, p)
    assert err.field == "xml" and "amplification" in str(err)


# -- 3. duplicate OSM ids, latitudes / longitudes out of range -------------------------------

NODES = [("0.00000903483", "0.00000897435"), ("0.00000903484", "0.00090640957"),
         ("0.00003613932", "0.00000897435"), ("0.00003613935", "0.00090640957"),
         ("0.00006324382", "0.00000897435"), ("0.00006324382", "0.00090640957")]


def node(i, lat, lon):
    return f'  <node id="{i}" lat="{lat}" lon="{lon}" />'


def way(i, a, b):
    return f'  <way id="{i}">\n    <nd ref="{a}" />\n    <nd ref="{b}" />\n  </way>'


def lanelet(rid, left, right):
    return (f'  <relation id="{rid}">\n    <member type="way" ref="{left}" role="left" />\n'
            f'    <member type="way" ref="{right}" role="right" />\n'
            '    <tag k="type" v="lanelet" />\n  </relation>')


def osm_map(tmp_path, *, nodes=None, ways=None, rels=None, name="m.osm"):
    nodes = nodes if nodes is not None else [node(i, *ll) for i, ll in enumerate(NODES, 1)]
    ways = ways if ways is not None else [way(10, 1, 2), way(11, 3, 4), way(12, 5, 6)]
    rels = rels if rels is not None else [lanelet(20, 11, 10), lanelet(21, 12, 11)]
    p = tmp_path / name
    p.write_text("\n".join(['<?xml version="1.0"?>', '<osm version="0.6">', *nodes, *ways,
                            *rels, "</osm>"]) + "\n")
    return p


def lines_of(path, needle):
    return [i for i, ln in enumerate(path.read_text().splitlines(), 1) if needle in ln]


def test_duplicate_node_id(tmp_path):
    nodes = [node(i, *ll) for i, ll in enumerate(NODES, 1)]
    nodes.append(node(3, "0.5", "0.5"))  # node 3 again, elsewhere
    p = osm_map(tmp_path, nodes=nodes)
    first, again = lines_of(p, '<node id="3"')
    err = fails(read_osm, p)
    assert err.row == "node 3" and err.field == "id" and err.file == str(p)
    assert "duplicate node id 3" in str(err) and f"lines {first} and {again}" in str(err)
    rep = LoadReport()
    g = read_osm(p, lenient=True, report=rep)
    assert g.ids.tolist() == [20, 21]  # the first node 3 is kept
    np.testing.assert_allclose(g.left_bounds[0], [[1, 4], [101, 4]], atol=1e-5)
    assert [e["element"] for e in rep.skipped] == ["node 3"]
    assert f"lines {first} and {again}" in rep.skipped[0]["reason"]


def test_duplicate_way_id(tmp_path):
    p = osm_map(tmp_path, ways=[way(10, 1, 2), way(11, 3, 4), way(12, 5, 6), way(10, 5, 6)])
    first, again = lines_of(p, '<way id="10"')
    err = fails(read_osm, p)
    assert err.row == "way 10" and err.field == "id"
    assert f"lines {first} and {again}" in str(err)
    rep = LoadReport()
    g = read_osm(p, lenient=True, report=rep)
    np.testing.assert_allclose(g.right_bounds[0], [[1, 1], [101, 1]], atol=1e-5)  # first way
    assert [e["element"] for e in rep.skipped] == ["way 10"]


def test_duplicate_relation_id(tmp_path):
    p = osm_map(tmp_path, rels=[lanelet(20, 11, 10), lanelet(21, 12, 11), lanelet(20, 12, 11)])
    err = fails(read_osm, p)
    assert err.row == "relation 20" and err.field == "id"
    rep = LoadReport()
    g = read_osm(p, lenient=True, report=rep)
    assert g.ids.tolist() == [20, 21]
    assert rep.skipped[0]["element"] == "relation 20"
    # two relations that are not lanelets are not read, so their ids do not matter
    area = ('  <relation id="30">\n    <member type="way" ref="10" role="outer" />\n'
            '    <tag k="type" v="multipolygon" />\n  </relation>')
    q = osm_map(tmp_path, rels=[lanelet(20, 11, 10), area, area], name="q.osm")
    assert read_osm(q).ids.tolist() == [20]


@pytest.mark.parametrize("attr, value", [("lat", "90.5"), ("lat", "-123"), ("lon", "180.01"),
                                         ("lon", "-400")])
def test_coordinates_out_of_range(tmp_path, attr, value):
    nodes = [node(i, *ll) for i, ll in enumerate(NODES, 1)]
    lat, lon = NODES[5]
    nodes[5] = node(6, value if attr == "lat" else lat, value if attr == "lon" else lon)
    p = osm_map(tmp_path, nodes=nodes)
    err = fails(read_osm, p)
    assert err.row == "node 6" and err.field == attr and "outside" in str(err)
    rep = LoadReport()
    g = read_osm(p, lenient=True, report=rep)
    assert g.ids.tolist() == [20]  # lanelet 21 uses node 6
    assert [e["element"] for e in rep.skipped] == ["node 6", "relation 21"]


@pytest.mark.parametrize("value", ["99999999999999999999", "1_0", "+"])
def test_bad_ids(tmp_path, value):
    nodes = [node(i, *ll) for i, ll in enumerate(NODES, 1)]
    p = osm_map(tmp_path, rels=[lanelet(value, 11, 10)], nodes=nodes)
    err = fails(read_osm, p)
    assert err.row == "relation" and err.field == "id"


def test_osm_problems_through_the_cli(tmp_path, capsys):
    nodes = [node(i, *ll) for i, ll in enumerate(NODES, 1)] + [node(3, "0.5", "0.5")]
    p = osm_map(tmp_path, nodes=nodes)
    assert "node 3" in one_line_error(capsys, "inspect", str(p))
    code = main(["inspect", str(p), "--lenient", "--json"])
    out, _ = capsys.readouterr()
    assert code == 0 and json.loads(out)["skipped"][0]["element"] == "node 3"


# -- 4. sizes <= 0, several interesting agents in one test case ------------------------------


@pytest.mark.parametrize("column, value", [("length", "0"), ("length", "-4.5"),
                                           ("width", "0.000"), ("width", "-1")])
def test_non_positive_size(tmp_path, column, value):
    rows = case_rows(tracks=("1", "2", "3"))
    rows = [with_cell(rows, i, column, value)[i] if 40 <= i < 80 else r
            for i, r in enumerate(rows)]  # track 2, lines 42..81
    p = write(tmp_path, rows)
    err = fails(read_case_file, p)
    assert err.row == 42 and err.field == column and "> 0" in str(err)
    rep = LoadReport()
    (s,) = read_case_file(p, lenient=True, report=rep)
    assert s.agents.ids.tolist() == ["1", "3"]
    assert [e["element"] for e in rep.skipped] == ["case 1 track 2"]
    assert rep.rows_read == 120 and rep.rows_loaded == 80 and rep.rows_dropped == 40


def test_non_positive_size_in_a_track_file(tmp_path):
    rows = [f"{t},{f},{f * 100},car,{f},{t},10,0,0,{0 if t == 2 else 4.5},1.8"
            for t in (1, 2) for f in range(1, 41)]
    p = write(tmp_path, rows, name="S_vehicle_tracks_000.csv", header=TRACK_HEADER)
    err = fails(read_track_files, p)
    assert err.row == 42 and err.field == "length"
    rep = LoadReport()
    (s,) = read_track_files(p, lenient=True, report=rep)
    assert s.agents.ids.tolist() == ["1"] and rep.skipped[0]["element"] == "track 2"


def test_empty_size_stays_unsized(tmp_path):
    rows = [r.rsplit(",", 2)[0] + ",," for r in case_rows()]
    (s,) = read_case_file(write(tmp_path, rows))
    assert not s.agents.size_valid.any()


def obs_rows(case, interesting):
    out = []
    for t in ("1", "2", "3"):
        for f in range(1, 11):
            out.append(f"{case},{t},{f},{f * 100},car,{f:.3f},{t}.000,10.000,0.000,0.000,4.500,"
                       f"1.800,1,{int(t in interesting)}")
    return out


def test_several_interesting_agents_in_a_test_case(tmp_path):
    header = HEADER + ",track_to_predict,interesting_agent"
    rows = obs_rows("1.0", {"1"}) + obs_rows("2.0", {"1", "3"}) + obs_rows("3.0", set())
    p = write(tmp_path, rows, name="S_obs.csv", header=header)
    err = fails(read_case_file, p)
    # case 2 starts at line 32; its track 3 (the second interesting one) at line 52
    assert err.row == 52 and err.field == "interesting_agent"
    assert "case 2 has 2 interesting_agent tracks (1, 3)" in str(err)
    rep = LoadReport()
    scenes = read_case_file(p, lenient=True, report=rep)
    assert [s.source.case_id for s in scenes] == [1, 3]
    assert scenes[0].interesting_agent.tolist() == [True, False, False]
    assert rep.skipped == [{"element": "case 2", "file": str(p), "row": 52,
                            "field": "interesting_agent",
                            "reason": "line 52, interesting_agent: case 2 has 2 interesting_agent"
                                      " tracks (1, 3); a test case has at most one"}]
    assert rep.rows_read == 90 and rep.rows_loaded == 60 and rep.rows_dropped == 30


# -- 5. header-only files, --max-cases < 1, ids beyond int64 ---------------------------------


def test_header_only_case_file(tmp_path, capsys):
    p = write(tmp_path, [], name="Empty_val.csv")
    rep = LoadReport()
    assert read_case_file(p, report=rep) == []
    assert rep.rows_read == 0 and any("no data rows" in w for w in rep.warnings)
    code = main(["inspect", str(p), "--json"])
    out, err = capsys.readouterr()
    assert code == 0
    assert "no data rows" in err and str(p) in err
    assert any("no data rows" in w for w in json.loads(out)["warnings"])


def test_header_only_track_file_and_gz(tmp_path):
    p = write(tmp_path, [], name="S_vehicle_tracks_000.csv.gz", header=TRACK_HEADER)
    rep = LoadReport()
    assert read_track_files(p, report=rep) == []
    assert any("no data rows" in w for w in rep.warnings)


@pytest.mark.parametrize("value", ["-1", "0"])
def test_max_cases_must_be_positive(tmp_path, capsys, value):
    p = write(tmp_path, case_rows(), name="Good_val.csv")
    msg = one_line_error(capsys, "inspect", str(p), "--max-cases", value)
    assert "--max-cases must be >= 1" in msg


@pytest.mark.parametrize(
    "column, value",
    [("frame_id", "1e20"), ("frame_id", "99999999999999999999"), ("frame_id", "5000000000"),
     ("timestamp_ms", "1e20"), ("timestamp_ms", "-99999999999999999999"),
     ("case_id", "1e20"), ("case_id", "9223372036854775808")],
)
def test_ids_beyond_int64(tmp_path, column, value):
    p = write(tmp_path, with_cell(case_rows(), 5, column, value))  # line 7
    err = fails(read_case_file, p)
    assert err.row == 7 and err.field == column and "out of range" in str(err)
    assert "-9223372036854775808" not in str(err)


def test_frame_id_beyond_int64_in_a_track_file(tmp_path, capsys):
    rows = [f"1,{f},{f * 100},car,{f},0,10,0,0,4.5,1.8" for f in range(1, 50)]
    rows[20] = rows[20].replace(",21,2100,", ",1e20,2100,")  # line 22
    p = write(tmp_path, rows, name="S_vehicle_tracks_000.csv", header=TRACK_HEADER)
    err = fails(read_track_files, p)
    assert err.row == 22 and err.field == "frame_id"
    assert "row 22, field frame_id" in one_line_error(capsys, "inspect", str(p))


def test_far_apart_frames_cost_no_memory(tmp_path):
    """Frame ids far apart are a few rows, not a (tracks x frames) grid."""
    far = 3_000_000
    rows = [f"1,{f},{f * 100},car,{f},0,10,0,0,4.5,1.8" for f in range(1, 41)]
    rows += [f"2,{f},{f * 100},car,{f},3,10,0,,4.5,1.8" for f in range(far, far + 40)]
    p = write(tmp_path, rows, name="S_vehicle_tracks_000.csv", header=TRACK_HEADER)
    q = write(tmp_path, rows[:40], name="T_vehicle_tracks_000.csv", header=TRACK_HEADER)
    read_track_files(q)  # warm up: first-use imports allocate too
    tracemalloc.start()
    try:
        rep = LoadReport()
        scenes = read_track_files(p, report=rep)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # windows of 40 frames every 10 from frame 1; the last one whose history ends in track 2
    last = (far - 10) // 10
    assert [s.source.case_id for s in scenes] == [0, 1, 2, 3, last]
    assert [s.agents.ids.tolist() for s in scenes] == [["1"]] * 4 + [["2"]]
    np.testing.assert_array_equal(scenes[-1].trajectory.timestamps_ms,
                                  np.arange(10 * last + 1, 10 * last + 41) * 100)
    assert scenes[-1].trajectory.valid[0].sum() == 31
    assert rep.rows_loaded == 71 and rep.rows_dropped == 9  # after the last full window
    assert peak < 20 * 2**20  # a dense grid would need > 100 MB here


# -- 6. line numbers of .csv.gz files --------------------------------------------------------


def many_rows():
    return case_rows(tracks=[str(t) for t in range(1, 11)])  # 400 rows, lines 2..401


def test_gz_bad_cell_names_the_decompressed_line(tmp_path):
    rows = many_rows()
    rows.insert(100, "")  # blank lines (102 and 203) are counted, not read
    rows.insert(201, "")
    rows = with_cell(rows, 299, "x", "abc")  # line 301 of the decompressed text
    p = write(tmp_path, rows, name="Bad_train.csv.gz")
    err = fails(read_case_file, p)
    assert err.row == 301 and err.field == "x"
    rep = LoadReport()
    read_case_file(p, lenient=True, report=rep)
    assert rep.skipped[0]["row"] == 301


def test_gz_malformed_row_is_quoted_as_text(tmp_path):
    rows = many_rows()
    rows[299] = rows[299] + ",extra"
    p = write(tmp_path, rows, name="Bad_train.csv.gz")
    err = fails(read_case_file, p)
    assert err.row == 301 and err.field == "(row)"
    assert repr(rows[299]) in str(err)  # the decompressed text of line 301
    rep = LoadReport()
    read_case_file(p, lenient=True, report=rep)
    assert rep.skipped[0]["element"] == "line 301"


def test_quoted_line_ends_follow_the_csv_reader(tmp_path):
    """A quoted cell spanning two lines: its row is named by its first line, later rows by
    theirs."""
    rows = case_rows()
    rows[3] = rows[3].replace(",car,", ',"c\nar",')  # lines 5 and 6
    rows.insert(6, "")  # a blank line 9
    rows = with_cell(rows, 20, "vy", "north")  # line 23
    p = write(tmp_path, rows)
    err = fails(read_case_file, p)
    assert err.row == 23 and err.field == "vy"


def test_bare_carriage_returns_end_lines(tmp_path):
    """A bare CR ends a line for the CSV reader, so it does for the line numbers."""
    rows = case_rows()
    rows[8] = rows[8] + "\r" + rows[9]  # lines 10 and 11
    del rows[9]
    rows.insert(2, "")  # a blank line 4
    rows = with_cell(rows, 20, "vy", "north")  # line 23
    p = write(tmp_path, rows)
    err = fails(read_case_file, p)
    assert err.row == 23 and err.field == "vy"


# -- 7. bounded memory: the decompressed-size cap of .csv.gz ---------------------------------


def test_default_cap():
    assert MAX_CSV_BYTES == 2 * 1024**3


def test_gzip_bomb_is_refused_before_parsing(tmp_path, monkeypatch):
    monkeypatch.setenv(MAX_CSV_BYTES_ENV, str(4 * 2**20))
    p = tmp_path / "Bomb_val.csv.gz"
    c = zlib.compressobj(9, zlib.DEFLATED, 31)
    with open(p, "wb") as f:
        f.write(c.compress((HEADER + "\n").encode()))
        block = b"\n" * 2**20
        for _ in range(16):  # 16 MB of blank lines in ~16 KB
            f.write(c.compress(block))
        f.write(c.flush())
    assert p.stat().st_size < 50_000
    tracemalloc.start()
    try:
        err = fails(read_case_file, p)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert "exceeds 4,194,304 bytes" in str(err) and MAX_CSV_BYTES_ENV in str(err)
    assert peak < 8 * 2**20  # the check streams: about one 1 MiB chunk at a time


def test_cap_keyword_and_environment(tmp_path, monkeypatch):
    p = write(tmp_path, many_rows(), name="Good_val.csv.gz")
    size = len(gzip.decompress(p.read_bytes()))
    assert check_gzip(p) == size
    fails(read_string_table, p, required=CASE_COLUMNS, max_bytes=size - 1)
    assert read_string_table(p, required=CASE_COLUMNS, max_bytes=size).num_rows == 400
    monkeypatch.setenv(MAX_CSV_BYTES_ENV, str(size - 1))
    fails(read_case_file, p)
    monkeypatch.setenv(MAX_CSV_BYTES_ENV, str(size))
    assert len(read_case_file(p)) == 1
    monkeypatch.setenv(MAX_CSV_BYTES_ENV, "lots")
    with pytest.raises(ConfigError, match=MAX_CSV_BYTES_ENV):
        read_case_file(p)
    monkeypatch.delenv(MAX_CSV_BYTES_ENV)
    # a plain .csv is not capped (its size is the file's)
    q = write(tmp_path, many_rows(), name="Good_train.csv")
    monkeypatch.setenv(MAX_CSV_BYTES_ENV, "10")
    assert len(read_case_file(q)) == 1


def test_multi_member_gzip_reads(tmp_path):
    text = ("\n".join([HEADER, *case_rows()]) + "\n").encode()
    p = tmp_path / "Two_val.csv.gz"
    p.write_bytes(gzip.compress(text[:1000]) + gzip.compress(text[1000:]))
    (s,) = read_case_file(p)
    assert s.trajectory.valid.sum() == 80


# -- found by the fuzz tests (tests/test_fuzz_readers.py) --------------------------------------


def test_track_id_with_a_control_character(tmp_path):
    """NUL is dropped by numpy strings: '1' and '1\\x00' would become two agents '1'."""
    rows = case_rows(tracks=("1", "2"))
    rows = [r.replace(",2,", ",1\x00,", 1) if i >= 40 else r for i, r in enumerate(rows)]
    p = write(tmp_path, rows)
    err = fails(read_case_file, p)
    assert err.row == 42 and err.field == "track_id" and "control character" in str(err)
    rep = LoadReport()
    (s,) = read_case_file(p, lenient=True, report=rep)
    s.validate()
    assert s.agents.ids.tolist() == ["1"]
    assert rep.rows_loaded == 40 and rep.rows_dropped == 40


def test_unknown_xml_encoding(tmp_path):
    p = tmp_path / "m.osm"
    p.write_text('<?xml version="1.0" encoding="nan"?>\n<osm version="0.6"></osm>\n')
    err = fails(read_osm, p)
    assert err.field == "xml" and "encoding" in str(err)


# -- report accounting -----------------------------------------------------------------------


def test_rows_dropped_is_counted_by_the_readers(tmp_path, interaction_tracks):
    rows = case_rows(tracks=("1", "2", "3")) + case_rows(case="2.0")
    rows = with_cell(rows, 45, "x", "abc")  # case 1 track 2 (line 47)
    rows = with_cell(rows, 7, "case_id", "x1")  # an unidentifiable row (line 9)
    rows[100] = rows[100] + ",9"  # malformed (line 102)
    p = write(tmp_path, rows)
    rep = LoadReport()
    scenes = read_case_file(p, lenient=True, report=rep, max_cases=1)
    assert len(scenes) == 1
    # 200 rows: 1 malformed + 1 unidentifiable + 40 of track 2 + 80 of case 2 (max_cases)
    assert rep.rows_read == 200
    assert rep.rows_dropped == 1 + 1 + 40 + 80
    assert rep.rows_loaded == 200 - 122 == int(scenes[0].trajectory.valid.sum())
    # track files: rows of kept tracks that fall in no window are dropped too
    rep = LoadReport()
    read_track_files(interaction_tracks, report=rep, stride=50)  # frames 41..50, 91..100 left
    assert rep.rows_read == 170 and rep.rows_loaded + rep.rows_dropped == 170
    assert rep.rows_dropped > 0
    assert LoadReport().merge(rep).rows_dropped == rep.rows_dropped
    assert rep.to_dict()["rows_dropped"] == rep.rows_dropped


def test_osm_writer_output_still_reads(tmp_path):
    """The reader's new checks accept what the writer writes (both formats)."""
    g = straight_lanes()
    for suffix in (".osm", ".osm_xy"):
        p = tmp_path / f"m{suffix}"
        write_osm(g, p)
        assert read_osm(p).ids.tolist() == g.ids.tolist()


def test_load_scenes_says_why_nothing_loaded(tmp_path):
    from thomas_env.data import load_dataset, load_scenes
    from thomas_env.data.interaction import CASE_COLUMNS
    from thomas_env.errors import ConfigError

    f = tmp_path / "Empty_val.csv"
    f.write_text(",".join(CASE_COLUMNS) + "\n")
    with pytest.raises(DataError, match="no scenes loaded: .*no data rows"):
        load_scenes(f)
    scenes, report = load_dataset(f)  # the report-returning twin does not raise
    assert scenes == [] and any("no data rows" in w for w in report.warnings)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ConfigError, match="max_cases"):
            load_dataset(f, max_cases=bad)


# ------------------------------------------------------------------ folders of a real download


def _v12_root(tmp_path):
    """A small INTERACTION v1.2-layout root: maps/ and one val case file."""
    from thomas_env.data import write_case_file as write_cases

    root = tmp_path / "root"
    (root / "maps").mkdir(parents=True)
    (root / "val").mkdir()
    scenes = [synthetic_scene(num_agents=3, seed=i) for i in range(2)]
    write_osm(scenes[0].lanes, root / "maps" / "synthetic.osm")
    write_cases(scenes, root / "val" / "synthetic_val.csv", kind="val")
    return root


def test_hidden_files_of_an_unpacked_download_are_skipped(tmp_path):
    """macOS leaves ``._X.csv`` (AppleDouble, binary) and ``__MACOSX/`` beside the files when
    a zip is unpacked or copied to exFAT: they used to stop every command."""
    from thomas_env.data import load_scenes
    from thomas_env.data._csv import glob_csv

    root = _v12_root(tmp_path)
    (root / "val" / "._synthetic_val.csv").write_bytes(b"\x00\x05\x16\x07\x00\x02Mac OS X")
    (root / "val" / ".hidden").mkdir()
    (root / "val" / ".hidden" / "x_val.csv").write_bytes(b"\x00junk")
    (root / "__MACOSX").mkdir()
    (root / "__MACOSX" / "vehicle_tracks_000.csv").write_bytes(b"\x00junk")
    assert [f.name for f in glob_csv(root / "val")] == ["synthetic_val.csv"]
    assert [f.name for f in glob_csv(root, "*/*")] == ["synthetic_val.csv"]
    assert len(load_scenes(root, split="val")) == 2


def test_a_case_file_given_plain_and_gzipped_is_refused(tmp_path, capsys):
    """``X_val.csv`` beside ``X_val.csv.gz`` (e.g. after ``gzip -k``): both were read, every
    case twice, with no warning."""
    from thomas_env.data import load_scenes

    root = _v12_root(tmp_path)
    src = root / "val" / "synthetic_val.csv"
    (root / "val" / "synthetic_val.csv.gz").write_bytes(gzip.compress(src.read_bytes()))
    with pytest.raises(DataError, match="synthetic_val.csv and synthetic_val.csv.gz are the "
                                        "same file twice"):
        load_scenes(root, split="val")
    assert main(["inspect", str(root)]) == 2
    assert "same file twice" in capsys.readouterr().err


def test_a_missing_map_is_said_by_the_commands_that_use_the_scenes(tmp_path, capsys):
    """Scenes without their map get an empty lane graph, which changes every map-based
    prediction: inspect and predict said so, evaluate, benchmark, train, preprocess and render
    were silent."""
    from thomas_env.data import LoadReport, load_scenes

    root = _v12_root(tmp_path)
    (root / "maps" / "synthetic.osm").unlink()
    report = LoadReport()
    load_scenes(root, split="val", report=report)
    assert report.missing_maps == ["synthetic"] and report.to_dict()["missing_maps"]
    say = "warning: no map for scenario(s) synthetic"
    assert main(["evaluate", "-p", "constant-velocity-v0", "--data", str(root),
                 "--no-progress"]) == 0
    assert say in capsys.readouterr().err
    assert main(["render", str(root), "--predictor", "none", "--out",
                 str(tmp_path / "f.png")]) == 0
    assert say in capsys.readouterr().err
    assert main(["train", "-p", "scalar-marginal-v0", "--data", str(root), "--split", "val",
                 "--no-val", "--epochs", "1", "--threads", "1", "--quiet",
                 "--out", str(tmp_path / "m.pt")]) == 0
    assert say in capsys.readouterr().err
    assert main(["preprocess", "--data", str(root), "--split", "val", "--quiet",
                 "--out", str(tmp_path / "cache")]) == 0
    assert say in capsys.readouterr().err
    manifest = json.loads((tmp_path / "cache" / "manifest.json").read_text())
    assert manifest["data"] == str(root.resolve())  # absolute: train --cache from anywhere


def test_a_root_without_the_split_names_the_folders_it_has(tmp_path):
    from thomas_env.data import load_scenes

    root = _v12_root(tmp_path)
    (root / "val").rename(root / "train")
    with pytest.raises(DataError, match="without a folder for split 'val'.*it has train beside"):
        load_scenes(root, split="val")


def test_case_or_track_files_beside_maps_load_with_their_maps(tmp_path, interaction_tracks,
                                                            interaction_map):
    """A folder holding case files (or recorded track files) with ``maps/`` beside them (the
    docs' "folder of case or track files") was refused as an INTERACTION root without the
    split's folder, by every command, while each file alone loaded with its map."""
    import shutil

    from predictors.common.cache import cache_sources
    from thomas_env.cli import main
    from thomas_env.data import load_scenes

    root = _v12_root(tmp_path)
    side = tmp_path / "side"
    shutil.copytree(root / "maps", side / "maps")
    shutil.copy(root / "val" / "synthetic_val.csv", side)
    scenes = load_scenes(side)
    alone = load_scenes(side / "synthetic_val.csv")
    assert [s.scene_id for s in scenes] == [s.scene_id for s in alone] and len(scenes) == 2
    assert all(s.lanes.num_lanelets > 0 for s in scenes)
    tasks, split = cache_sources(str(side), "val")
    assert tasks == [[str(side / "synthetic_val.csv")]] and split is None
    assert main(["inspect", str(side)]) == 0
    # recorded track files beside their map
    tracks = tmp_path / "trk"
    (tracks / "maps").mkdir(parents=True)
    shutil.copy(interaction_map, tracks / "maps")
    shutil.copy(interaction_tracks, tracks)
    got = load_scenes(tracks)
    assert got and all(s.lanes.num_lanelets > 0 for s in got)
    assert len(got) == len(load_scenes(tracks / interaction_tracks.name))
    # a root with maps/ and nothing of its own to read is still the clear error
    (side / "synthetic_val.csv").unlink()
    with pytest.raises(DataError, match="without a folder for split 'val'.*no case or track"):
        load_scenes(side)


def test_upper_case_suffixes_are_read_in_a_folder_as_by_name(tmp_path):
    """X_val.CSV (a download from a Windows tool) loaded by name but not in its folder."""
    from thomas_env.data import load_scenes

    root = _v12_root(tmp_path)
    f = root / "val" / "synthetic_val.csv"
    f.rename(f.with_name("synthetic_val.CSV"))
    assert len(load_scenes(root)) == 2
    up = root / "val" / "synthetic_val.CSV"
    (root / "val" / "synthetic_val.csv.GZ").write_bytes(gzip.compress(up.read_bytes()))
    up.unlink()
    assert len(load_scenes(root)) == 2
