"""Bad input: each gives a DataError naming the file, the row (line / OSM element) and the field;
``lenient`` skips bad tracks with a report and never drops rows silently."""

from __future__ import annotations

import pytest

from thomas_env.cli import main
from thomas_env.data import LoadReport, load_dataset
from thomas_env.data.interaction import read_case_file, read_track_files
from thomas_env.data.osm import read_osm
from thomas_env.errors import DataError

HEADER = "case_id,track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"


def case_rows(tracks=("1", "2"), frames=range(1, 41), case="1.0"):
    """Rows of one good case: line 2 is track 1 frame 1, line 41 track 1 frame 40, ..."""
    out = []
    for t in tracks:
        for f in frames:
            if t.startswith("P"):
                out.append(f"{case},{t},{f},{f * 100},pedestrian/bicycle,{f:.3f},5.000,1.000,"
                           "0.000,,,")
            else:
                out.append(f"{case},{t},{f},{f * 100},car,{f:.3f},{t}.000,10.000,0.000,0.000,"
                           "4.500,1.800")
    return out


def write(tmp_path, rows, name="Bad_train.csv", header=HEADER):
    p = tmp_path / name
    p.write_text("\n".join([header, *rows]) + "\n")
    return p


def fails(fn, *args, **kw) -> DataError:
    with pytest.raises(DataError) as e:
        fn(*args, **kw)
    return e.value


def assert_names(err: DataError, path, row, field):
    assert err.file == str(path)
    assert err.row == row
    assert err.field == field
    msg = str(err)
    # a CSV line is "row N"; an OSM element ("way 12") or an XML line ("line 4") names itself
    where = f"row {row}" if isinstance(row, int) else f", {row}, "
    assert str(path) in msg and where in msg and f"field {field}" in msg
    assert "row line" not in msg and "row way" not in msg


def test_good_file_loads(tmp_path):
    p = write(tmp_path, case_rows())
    (s,) = read_case_file(p)
    assert s.num_agents == 2 and s.trajectory.valid.all()


# -- columns -----------------------------------------------------------------------------


def test_missing_column(tmp_path):
    rows = [",".join(r.split(",")[:6] + r.split(",")[7:]) for r in case_rows()]
    header = HEADER.replace(",y,", ",")
    p = write(tmp_path, rows, header=header)
    assert_names(fails(read_case_file, p), p, 1, "y")


def test_renamed_column(tmp_path):
    p = write(tmp_path, case_rows(), header=HEADER.replace(",x,", ",pos_x,"))
    err = fails(read_case_file, p)
    assert_names(err, p, 1, "x")
    assert "pos_x" in str(err)  # what was found instead


def test_missing_column_in_track_file(tmp_path):
    p = tmp_path / "vehicle_tracks_000.csv"
    p.write_text("track_id,frame_id,timestamp_ms,agent_type,x,y,vx,psi_rad,length,width\n"
                 "1,1,100,car,1,2,3,0,4,2\n")
    assert_names(fails(read_track_files, p), p, 1, "vy")


# -- cells -------------------------------------------------------------------------------


def _with_cell(rows, index, column, value):
    rows = list(rows)
    cells = rows[index].split(",")
    cells[HEADER.split(",").index(column)] = value
    rows[index] = ",".join(cells)
    return rows


@pytest.mark.parametrize("column", ["x", "vx", "psi_rad", "length", "frame_id", "case_id"])
def test_non_numeric_cell(tmp_path, column):
    p = write(tmp_path, _with_cell(case_rows(), 5, column, "abc"))  # data row 5 = line 7
    err = fails(read_case_file, p)
    assert_names(err, p, 7, column)
    assert "abc" in str(err)


@pytest.mark.parametrize("value", ["nan", "NaN", "inf", "-inf"])
def test_nan_or_inf(tmp_path, value):
    p = write(tmp_path, _with_cell(case_rows(), 10, "y", value))
    err = fails(read_case_file, p)
    assert_names(err, p, 12, "y")
    assert "finite" in str(err) and "leave the cell empty" in str(err)
    assert "np.float64" not in str(err)  # the value as Python writes it: nan, inf


def test_empty_required_cell(tmp_path):
    p = write(tmp_path, _with_cell(case_rows(), 3, "vy", ""))
    assert_names(fails(read_case_file, p), p, 5, "vy")


def test_malformed_row_and_blank_lines(tmp_path):
    rows = case_rows()
    rows.insert(2, "")  # a blank line (line 4): skipped but counted
    rows[5] = rows[5] + ",extra"  # line 7 has 13 cells
    p = write(tmp_path, rows)
    assert_names(fails(read_case_file, p), p, 7, "(row)")
    # line numbers after the blank line stay right
    rows = case_rows()
    rows.insert(2, "")
    rows = _with_cell(rows, 8, "x", "oops")
    p = write(tmp_path, rows, name="Bad2_train.csv")
    assert_names(fails(read_case_file, p), p, 10, "x")


# -- tracks ------------------------------------------------------------------------------


def test_duplicate_track_frame(tmp_path):
    rows = case_rows()
    rows.insert(20, rows[10])  # track 1 frame 11 again at line 22 (not next to line 12)
    p = write(tmp_path, rows)
    err = fails(read_case_file, p)
    assert_names(err, p, 22, "frame_id")
    assert "duplicate" in str(err) and "line 12" in str(err)
    rows = case_rows()
    rows.insert(11, rows[10])  # right after the first one
    p = write(tmp_path, rows, name="Bad2_train.csv")
    assert_names(fails(read_case_file, p), p, 13, "frame_id")


def test_frames_go_backwards(tmp_path):
    rows = case_rows()
    rows[10], rows[11] = rows[11], rows[10]  # lines 12, 13: frame 12 then 11
    p = write(tmp_path, rows)
    err = fails(read_case_file, p)
    assert_names(err, p, 13, "frame_id")
    assert "backwards" in str(err)


@pytest.mark.parametrize("column", ["length", "width"])
def test_size_changes_within_track(tmp_path, column):
    p = write(tmp_path, _with_cell(case_rows(), 30, column, "9.000"))
    err = fails(read_case_file, p)
    assert_names(err, p, 32, column)
    assert "changes" in str(err)


def test_size_changes_in_track_file(tmp_path):
    p = tmp_path / "vehicle_tracks_000.csv"
    body = [f"7,{f},{f * 100},car,{f},0,10,0,0,{4.5 if f != 30 else 4.6},1.8" for f in
            range(1, 50)]
    p.write_text("track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width\n"
                 + "\n".join(body) + "\n")
    err = fails(read_track_files, p)
    assert_names(err, p, 31, "length")
    assert "track 7" in str(err)


def test_heading_present_on_some_rows_only(tmp_path):
    p = write(tmp_path, _with_cell(case_rows(), 4, "psi_rad", ""))
    assert_names(fails(read_case_file, p), p, 6, "psi_rad")


def test_frame_outside_case(tmp_path):
    p = write(tmp_path, case_rows(frames=range(1, 42)))  # frame 41 of track 1 at line 42
    assert_names(fails(read_case_file, p), p, 42, "frame_id")


def test_timestamps_disagree_within_a_frame(tmp_path):
    p = write(tmp_path, _with_cell(case_rows(), 45, "timestamp_ms", "999"))  # track 2 frame 6
    assert_names(fails(read_case_file, p), p, 47, "timestamp_ms")


# -- unknown file type -------------------------------------------------------------------


def test_unknown_file_type(tmp_path):
    p = tmp_path / "scene.txt"
    p.write_text("hello\n")
    err = fails(load_dataset, p)
    # a file type is not tied to a row: the error names the file and the field only
    assert err.file == str(p) and err.field == "suffix" and err.row is None
    assert "unknown file type" in str(err)
    q = tmp_path / "other.csv"
    q.write_text("a,b\n1,2\n")
    err = fails(load_dataset, q)
    assert err.file == str(q) and err.row == 1 and err.field == "track_id"


def test_missing_path():
    err = fails(load_dataset, "/nonexistent/thomas-env/data.csv")
    assert err.field == "path"


# -- lenient -----------------------------------------------------------------------------


def test_lenient_skips_bad_tracks_and_reports_them(tmp_path):
    rows = case_rows(tracks=("1", "2", "3", "P4"))
    rows = _with_cell(rows, 45, "x", "abc")  # track 2 (line 47)
    rows = _with_cell(rows, 90, "width", "2.5")  # track 3 (line 92)
    p = write(tmp_path, rows)
    fails(read_case_file, p)  # strict
    rep = LoadReport()
    (s,) = read_case_file(p, lenient=True, report=rep)
    assert s.agents.ids.tolist() == ["1", "P4"]
    assert rep.rows_read == 160 and rep.rows_loaded == 80
    assert [e["element"] for e in rep.skipped] == ["case 1 track 2", "case 1 track 3"]
    assert rep.skipped[0]["row"] == 47 and rep.skipped[0]["field"] == "x"
    assert rep.skipped[1]["row"] == 92 and rep.skipped[1]["field"] == "width"
    assert all(e["file"] == str(p) for e in rep.skipped)
    assert len(rep.warnings) == 1
    assert "case 1 track 2" in rep.warnings[0] and "case 1 track 3" in rep.warnings[0]


def test_lenient_drops_unidentifiable_rows_one_by_one(tmp_path):
    rows = _with_cell(case_rows(), 7, "case_id", "x1")  # line 9
    p = write(tmp_path, rows)
    rep = LoadReport()
    (s,) = read_case_file(p, lenient=True, report=rep)
    assert rep.rows_read == 80 and rep.rows_loaded == 79
    assert rep.skipped[0]["element"] == "line 9"
    assert s.trajectory.valid.sum() == 79


def test_lenient_malformed_row(tmp_path):
    rows = case_rows()
    rows[3] = rows[3] + ",9"
    p = write(tmp_path, rows)
    rep = LoadReport()
    read_case_file(p, lenient=True, report=rep)
    assert rep.rows_read == 80 and rep.rows_loaded == 79
    assert rep.skipped[0]["element"] == "line 5"


# -- maps --------------------------------------------------------------------------------

NODES = "".join(
    f'<node id="{i}" lat="{lat}" lon="{lon}" />'
    for i, (lat, lon) in enumerate(
        [("0.00000903483", "0.00000897435"), ("0.00000903484", "0.00090640957"),
         ("0.00003613932", "0.00000897435"), ("0.00003613935", "0.00090640957"),
         ("0.00006324382", "0.00000897435"), ("0.00006324382", "0.00090640957")], start=1)
)
WAYS = ('<way id="10"><nd ref="1" /><nd ref="2" /></way>'
        '<way id="11"><nd ref="3" /><nd ref="4" /></way>'
        '<way id="12"><nd ref="5" /><nd ref="6" /></way>')


def lanelet(rid, left, right, extra=""):
    return (f'<relation id="{rid}"><member type="way" ref="{left}" role="left" />'
            f'<member type="way" ref="{right}" role="right" />{extra}'
            '<tag k="type" v="lanelet" /><tag k="subtype" v="road" /></relation>')


def osm(tmp_path, body, name="m.osm"):
    p = tmp_path / name
    p.write_text(f'<?xml version="1.0"?><osm version="0.6">{body}</osm>')
    return p


def test_relation_points_to_missing_way(tmp_path):
    p = osm(tmp_path, NODES + WAYS + lanelet(20, 11, 10) + lanelet(21, 12, 99))
    err = fails(read_osm, p)
    assert_names(err, p, "relation 21", "right")
    assert "way 99" in str(err)
    rep = LoadReport()
    g = read_osm(p, lenient=True, report=rep)
    assert g.ids.tolist() == [20]
    assert rep.skipped == [{"element": "relation 21", "file": str(p),
                            "reason": "right bound refers to way 99, which is not in the file"}]


def test_way_points_to_missing_node(tmp_path):
    ways = WAYS.replace('<nd ref="6" />', '<nd ref="66" />')
    p = osm(tmp_path, NODES + ways + lanelet(20, 11, 10) + lanelet(21, 12, 11))
    err = fails(read_osm, p)
    assert_names(err, p, "way 12", "nd")
    assert "node 66" in str(err) and "lanelet 21" in str(err)
    rep = LoadReport()
    g = read_osm(p, lenient=True, report=rep)
    assert g.ids.tolist() == [20]
    assert rep.skipped[0]["element"] == "relation 21" and "node 66" in rep.skipped[0]["reason"]


def test_bad_node_coordinate(tmp_path):
    p = osm(tmp_path, NODES.replace('lat="0.00006324382" lon="0.00090640957"',
                                    'lat="north" lon="0.00090640957"') + WAYS
            + lanelet(20, 11, 10) + lanelet(21, 12, 11))
    assert_names(fails(read_osm, p), p, "node 6", "lat")
    rep = LoadReport()
    g = read_osm(p, lenient=True, report=rep)
    assert g.ids.tolist() == [20]
    assert [e["element"] for e in rep.skipped] == ["node 6", "relation 21"]


def test_unbuildable_lanelets_are_skipped_never_fatal(tmp_path):
    two_left = ('<relation id="22"><member type="way" ref="10" role="left" />'
                '<member type="way" ref="12" role="left" />'
                '<member type="way" ref="11" role="right" />'
                '<tag k="type" v="lanelet" /></relation>')
    same = lanelet(23, 10, 10)
    one_node = '<way id="13"><nd ref="1" /></way>' + lanelet(24, 13, 10)
    bad_area = ('<relation id="30"><member type="way" ref="77" role="outer" />'
                '<tag k="type" v="multipolygon" /></relation>')
    p = osm(tmp_path, NODES + WAYS + lanelet(20, 11, 10) + two_left + same + one_node
            + bad_area + lanelet(21, 12, 11))
    rep = LoadReport()
    g = read_osm(p, report=rep)  # strict mode too
    assert g.ids.tolist() == [20, 21]
    assert [e["element"] for e in rep.skipped] == ["relation 22", "relation 23", "relation 24"]
    assert "2 left bounds" in rep.skipped[0]["reason"]
    assert "both the left and the right" in rep.skipped[1]["reason"]
    assert "1 node" in rep.skipped[2]["reason"]
    assert rep.lanelets == 2


def test_map_not_xml_or_not_osm(tmp_path):
    p = tmp_path / "broken.osm"
    p.write_text('<?xml version="1.0"?><osm><node id="1" lat="0" lon="0"></osm>')
    err = fails(read_osm, p)
    assert err.file == str(p) and err.field == "xml" and err.row == "line 1"
    q = tmp_path / "other.osm"
    q.write_text("<gpx></gpx>")
    assert fails(read_osm, q).field == "xml"
    r = tmp_path / "map.xodr"
    r.write_text("<OpenDRIVE/>")
    assert fails(read_osm, r).field == "suffix"


# -- CLI ---------------------------------------------------------------------------------


def test_cli_prints_one_line_and_exits_2(tmp_path, capsys):
    p = write(tmp_path, _with_cell(case_rows(), 5, "x", "abc"))
    assert main(["inspect", str(p)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert f"file {p}, row 7, field x" in lines[0]
    assert "Traceback" not in err


def test_cli_debug_shows_the_traceback(tmp_path):
    p = write(tmp_path, _with_cell(case_rows(), 5, "x", "abc"))
    with pytest.raises(DataError):
        main(["--debug", "inspect", str(p)])
