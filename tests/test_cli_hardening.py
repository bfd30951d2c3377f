"""Bad CLI input gets one line and exit 2 before any work; evaluation settings that used to
mislead (first-N case selection, missing SCR-divisor note, shuffle labels, threads)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from thomas_env.cli import main

REPO = Path(__file__).resolve().parents[1]


def _run(capsys, *args):
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_evaluate_out_onto_a_file_fails_before_loading(tmp_path, capsys):
    f = tmp_path / "results.txt"
    f.write_text("keep me")
    t0 = time.perf_counter()
    code, _, err = _run(capsys, "evaluate", "-p", "constant-velocity-v0", "--out", str(f))
    assert code == 2
    assert "is a file" in _one_error_line(err)
    assert "loading" not in err  # nothing was computed
    assert f.read_text() == "keep me"
    assert time.perf_counter() - t0 < 30  # generous; the point is: no evaluation ran


def test_evaluate_out_in_an_unwritable_place_fails_before_loading(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    code, _, err = _run(capsys, "evaluate", "-p", "constant-velocity-v0", "--out",
                        str(f / "sub"))
    assert code == 2
    assert "cannot write there" in _one_error_line(err)
    assert "loading" not in err


def test_benchmark_out_onto_a_file_fails_before_loading(tmp_path, capsys):
    f = tmp_path / "bench.txt"
    f.write_text("x")
    code, _, err = _run(capsys, "benchmark", "--out", str(f), "--no-progress")
    assert code == 2 and "is a file" in _one_error_line(err)


def test_checkpoint_for_a_predictor_without_weights(tmp_path, capsys):
    ck = tmp_path / "w.pt"
    ck.write_bytes(b"not used")
    code, _, err = _run(capsys, "evaluate", "-p", "constant-velocity-v0", "-c", str(ck),
                        "--max-cases", "2")
    assert code == 2
    assert "has no weights to load" in _one_error_line(err)


@pytest.mark.parametrize("size", ["0", "-5", "100000"])
def test_render_size_out_of_range(tmp_path, capsys, size):
    code, _, err = _run(capsys, "render", "--size", size, "--out", str(tmp_path / "x.png"))
    assert code == 2
    assert "--size must be in" in _one_error_line(err)
    assert not (tmp_path / "x.png").exists()


def test_max_cases_is_an_even_spread(capsys):
    """The bundled val split is sorted by scenario (the first 150 cases are highway): 8 cases
    must come from every scenario, and stderr says how they were chosen."""
    code, out, err = _run(capsys, "evaluate", "-p", "constant-velocity-v0", "--max-cases", "8",
                          "--by-scenario", "--json", "--no-progress")
    assert code == 0
    d = json.loads(out)
    scen = {r["scenario"] for r in d["by_scenario"]}
    assert scen == {"highway-v0", "merge-v0", "roundabout-v0", "intersection-v0"}
    assert "evenly spread" in err


def test_table_says_when_scr_divides_by_fewer_modes(capsys):
    code, out, _ = _run(capsys, "evaluate", "-p", "constant-velocity-v0", "-p",
                        "kinematic-ctra-v0", "--max-cases", "4", "--no-progress")
    assert code == 0
    text = " ".join(out.split())
    assert "constant-velocity-v0 returns 1 mode" in text and "divides by 1" in text
    assert "kinematic-ctra-v0 returns" not in text


def test_markdown_table_notes_fewer_modes():
    from thomas_env.data import load_scenes
    from thomas_env.evaluation import RunOptions, evaluate, to_markdown

    scenes = load_scenes(None, split="val", max_cases=3)
    md = to_markdown(evaluate(["constant-velocity-v0"], scenes, run=RunOptions(progress=False)))
    assert "Note: constant-velocity-v0 returns 1 mode" in md


def test_shuffle_modes_seeds_repeats_and_labels(capsys):
    code, out, _ = _run(capsys, "evaluate", "-p", "kinematic-ctra-v0", "--shuffle-modes",
                        "--shuffle-repeats", "2", "--shuffle-seed", "5", "--max-cases", "12",
                        "--json", "--no-progress")
    assert code == 0
    rows = json.loads(out)["results"]
    names = [r["predictor"] for r in rows]
    assert names == ["kinematic-ctra-v0", "kinematic-ctra-v0[modes shuffled, seed 5]",
                     "kinematic-ctra-v0[modes shuffled, seed 6]"]
    # the marginal metrics are those of the original; the draws are different draws
    for r in rows[1:]:
        assert r["minADE"] == pytest.approx(rows[0]["minADE"])
    assert rows[1]["minSADE"] != rows[2]["minSADE"]
    code, _, err = _run(capsys, "evaluate", "-p", "kinematic-ctra-v0", "--shuffle-modes",
                        "--shuffle-repeats", "0")
    assert code == 2 and "--shuffle-repeats" in _one_error_line(err)


def test_progress_bar_shows_names_with_brackets():
    """rich reads ``[modes shuffled]`` as markup: both bars showed the same name."""
    from rich.text import Text

    from thomas_env.evaluation.runner import _Progress

    names = ["p-v0", "p-v0[modes shuffled]"]
    with _Progress(True, names, 1) as bar:
        shown = [Text.from_markup(t.description).plain for t in bar._bar.tasks]
    assert shown == names


def test_threads_defaults_and_checks(monkeypatch):
    from thomas_env import threads
    from thomas_env.errors import ConfigError

    monkeypatch.setattr(threads, "available_cores", lambda: 2)
    assert threads.default_threads(1) == 1 and threads.default_threads(4) == 1
    monkeypatch.setattr(threads, "available_cores", lambda: 16)
    assert threads.default_threads(1) == 8 and threads.default_threads(5) == 3
    assert threads.resolve_threads(None, 5) == 3 and threads.resolve_threads(0) == 8
    assert threads.resolve_threads(2) == 2
    for bad in (-1, 1.5, "2", True):
        with pytest.raises(ConfigError, match="threads"):
            threads.resolve_threads(bad)


def test_evaluate_threads_option(capsys):
    import torch

    before = torch.get_num_threads()
    try:
        code, out, _ = _run(capsys, "evaluate", "-p", "constant-velocity-v0", "--max-cases",
                            "2", "--threads", "1", "--json", "--no-progress")
        assert code == 0 and json.loads(out)["settings"]["threads"] == 1
        assert torch.get_num_threads() == 1
        code, _, err = _run(capsys, "evaluate", "-p", "constant-velocity-v0", "--threads",
                            "-2")
        assert code == 2 and "threads" in _one_error_line(err)
    finally:
        torch.set_num_threads(before)


class ThreadProbe:
    """A picklable predictor that reports the torch thread count of the process it runs in."""

    name = "thread-probe-v0"
    num_modes = 1

    def predict_batch(self, snaps):
        return [self.predict(s) for s in snaps]

    def predict(self, snap):
        import numpy as np
        import torch

        from thomas_env.datatypes import JointPrediction

        n = torch.get_num_threads()
        xy = np.repeat(snap.current_xy[None, :, None], snap.future_steps, axis=2)
        xy = xy.copy()
        xy[..., 0] += 1000.0 * n  # the thread count shows in the displacement [m]
        return JointPrediction(trajectories=xy, probabilities=np.ones(1))


def test_worker_processes_use_the_thread_setting():
    import torch

    from thomas_env.data import load_scenes
    from thomas_env.evaluation import EvaluationConfig, RunOptions, evaluate

    scenes = load_scenes(None, split="val", max_cases=4)
    before = torch.get_num_threads()
    try:
        two = evaluate([ThreadProbe()], scenes, EvaluationConfig(batch_size=2),
                       RunOptions(workers=2, progress=False, threads=2))
        one = evaluate([ThreadProbe()], scenes,
                       run=RunOptions(workers=1, progress=False, threads=1))
    finally:
        torch.set_num_threads(before)
    # the displacement is 1000 m per thread of the process that predicted
    assert 1950 < two.results[0].mean("minADE") < 2050
    assert 950 < one.results[0].mean("minADE") < 1050
    assert two.settings["threads"] == 2 and one.settings["threads"] == 1


def test_process_backend_from_an_unguarded_script_fails_fast(tmp_path):
    script = tmp_path / "noguard.py"
    script.write_text(textwrap.dedent("""
        from thomas_env.data import load_scenes
        from thomas_env.evaluation import RunOptions, evaluate
        scenes = load_scenes(None, split="val", max_cases=4)
        evaluate(["constant-velocity-v0"], scenes, run=RunOptions(workers=2, progress=False))
        print("finished")
    """))
    guarded = tmp_path / "guarded.py"
    guarded.write_text(textwrap.dedent("""
        from thomas_env.data import load_scenes
        from thomas_env.evaluation import RunOptions, evaluate
        if __name__ == "__main__":
            scenes = load_scenes(None, split="val", max_cases=4)
            evaluate(["constant-velocity-v0"], scenes, run=RunOptions(workers=2, progress=False))
            print("finished")
    """))
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    assert r.returncode != 0 and "finished" not in r.stdout
    assert '__name__ == "__main__"' in r.stderr
    ok = subprocess.run([sys.executable, str(guarded)], capture_output=True, text=True,
                        timeout=120, cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert "finished" in ok.stdout


def test_future_steps_longer_than_the_log_says_so(capsys):
    code, out, err = _run(capsys, "evaluate", "-p", "constant-velocity-v0", "--future-steps",
                          "50", "--max-cases", "3", "--no-progress")
    assert code == 2 and out == ""
    assert "longer than the logged future of every case" in _one_error_line(err)



@pytest.mark.parametrize("keep_steps", [False, True])
def test_cases_without_any_future_state_are_refused(keep_steps):
    """Test-split cases hold the history only (INTERACTION test files, AV2 test scenarios):
    evaluating them says so instead of printing a table of n/a with 0 cases."""
    import dataclasses

    from thomas_env.data import load_scenes
    from thomas_env.errors import ConfigError
    from thomas_env.evaluation import RunOptions, evaluate

    scenes = []
    for s in load_scenes(None, split="val", max_cases=2):
        tr = s.trajectory
        if keep_steps:  # the future's steps are there, but no agent is logged in them
            valid = tr.valid.copy()
            valid[:, s.history_steps:] = False
            tr = dataclasses.replace(tr, valid=valid)
        else:
            tr = tr.slice_time(0, s.history_steps)
        scenes.append(dataclasses.replace(s, trajectory=tr))
    with pytest.raises(ConfigError, match="has a logged state after its current step"):
        evaluate(["constant-velocity-v0"], scenes, run=RunOptions(progress=False))


def test_cases_whose_only_future_is_the_egos_are_refused():
    """INTERACTION's test_conditional files log the ego's future only: nothing is scored, and
    evaluate printed a table of n/a on 0 cases."""
    import dataclasses

    import numpy as np

    from thomas_env.data import load_scenes
    from thomas_env.errors import ConfigError
    from thomas_env.evaluation import RunOptions, evaluate

    scenes = []
    for s in load_scenes(None, split="val", max_cases=3):
        ego = np.zeros(s.num_agents, bool)
        ego[int(np.flatnonzero(s.tracks_to_predict)[0])] = True  # val cases name no ego
        valid = s.trajectory.valid.copy()
        valid[~ego, s.history_steps:] = False
        scenes.append(dataclasses.replace(s, interesting_agent=ego, trajectory=dataclasses.replace(
            s.trajectory, valid=valid)))
    with pytest.raises(ConfigError, match="has a scored agent"):
        evaluate(["constant-velocity-v0"], scenes, run=RunOptions(progress=False))

def test_some_cases_with_a_short_future_are_counted():
    import dataclasses

    from thomas_env.data import load_scenes
    from thomas_env.evaluation import RunOptions, evaluate

    scenes = load_scenes(None, split="val", max_cases=3)
    short = scenes[0]
    tr = short.trajectory.slice_time(0, 30)
    scenes[0] = dataclasses.replace(short, trajectory=tr)
    res = evaluate(["constant-velocity-v0"], scenes, run=RunOptions(progress=False))
    assert res.settings["cases_with_short_future"] == 1
    assert res.results[0].valid["minADE"].tolist() == [False, True, True]


ENTRY = """\
import atexit, os, sys
from pathlib import Path
marker = Path(sys.argv.pop(1))
atexit.register(marker.write_text, "torn down")
if os.environ.get("TEST_GROUP"):  # as predictors.common.training does on init_process_group
    from thomas_env.process import PROCESS_GROUP, note_started
    note_started(PROCESS_GROUP)
from thomas_env.cli import entry
entry()
"""


@pytest.mark.parametrize("group", [False, True])
def test_a_process_that_started_a_process_group_leaves_without_teardown(tmp_path, group):
    # a process that started a torch.distributed group (train under torchrun) ends with
    # os._exit after flushing: no interpreter teardown (where torch 2.13's leaked gloo threads
    # can abort a finished run), yet stdout, which a pipe buffers, arrives whole and the exit
    # code is main()'s. WORLD_SIZE alone (a pod of a PyTorchJob, say) keeps the teardown, and
    # with it Ray's shutdown and atexit.
    script = tmp_path / "entry.py"
    script.write_text(ENTRY)
    env = {k: v for k, v in __import__("os").environ.items()
           if k not in ("RANK", "THOMAS_ENV_DEBUG", "TEST_GROUP")}
    env["WORLD_SIZE"] = "2"
    if group:
        env["TEST_GROUP"] = "1"
    ok, bad = tmp_path / "ok.txt", tmp_path / "bad.txt"
    r = subprocess.run([sys.executable, str(script), str(ok), "list", "--json"], cwd=REPO,
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "constant-velocity-v0" in json.dumps(json.loads(r.stdout))
    e = subprocess.run([sys.executable, str(script), str(bad), "evaluate", "--predictor",
                        "no-such-predictor"], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=120)
    assert e.returncode == 2 and "no-such-predictor" in e.stderr
    # --debug re-raises: the traceback and exit code 1 either way, the teardown as above
    dbg = tmp_path / "debug.txt"
    d = subprocess.run([sys.executable, str(script), str(dbg), "--debug", "evaluate",
                        "--predictor", "no-such-predictor"], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=120)
    assert d.returncode == 1 and "Traceback" in d.stderr and "no-such-predictor" in d.stderr
    assert ok.exists() == bad.exists() == dbg.exists() == (not group)


def test_ctrl_c_and_typer_exit_keep_their_exit_codes(capsys):
    """Without click's standalone mode, a Ctrl-C (KeyboardInterrupt, which click turns into
    exit code 130) and typer.Exit(code) came back as main()'s return value 0."""
    import typer

    from thomas_env import cli

    @cli.app.command("zz-exit-codes")
    def _codes(kind: str = "interrupt") -> None:
        if kind == "interrupt":
            raise KeyboardInterrupt
        if kind == "exit":
            raise typer.Exit(code=3)

    try:
        assert main(["zz-exit-codes"]) == 130
        assert "interrupted" in capsys.readouterr().err
        assert main(["zz-exit-codes", "--kind", "exit"]) == 3
        assert main(["zz-exit-codes", "--kind", "ok"]) == 0
        assert main(["zz-exit-codes", "--no-such-option"]) == 2
    finally:
        cli.app.registered_commands[:] = [c for c in cli.app.registered_commands
                                          if c.name != "zz-exit-codes"]


def test_debug_is_taken_after_the_command_too(capsys):
    """The internal-error line says "rerun with --debug"; put after the command (where a user
    appends it) it was "No such option: --debug"."""
    from thomas_env.errors import ConfigError

    assert main(["list", "--json", "--debug"]) == 0
    json.loads(capsys.readouterr().out)
    with pytest.raises(ConfigError, match="nope-v0"):  # --debug: raised, not one line
        main(["evaluate", "--predictor", "nope-v0", "--debug"])
    assert main(["evaluate", "--predictor", "nope-v0"]) == 2


def test_a_split_that_the_data_cannot_pick_is_not_reported(tmp_path, capsys):
    """evaluate --data ROOT/val --split train scored the val cases and reported them as train
    (settings and table); a root's --split still picks its folder."""
    import shutil

    from thomas_env.data import default_data_dir

    src = default_data_dir()
    shutil.copytree(src / "val", tmp_path / "val")
    shutil.copytree(src / "maps", tmp_path / "maps")
    args = ["evaluate", "-p", "constant-velocity-v0", "--max-cases", "4", "--json",
            "--no-progress"]
    assert main(args + ["--data", str(tmp_path / "val"), "--split", "train"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["settings"]["split"] == "val"
    assert "--split train does not pick from" in err and "its cases are val cases" in err
    assert main(args + ["--data", str(tmp_path), "--split", "val"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["settings"]["split"] == "val" and "does not pick" not in err


def test_evaluate_refuses_a_second_checkpoint_for_one_id_and_a_negative_shuffle_seed(
        tmp_path, capsys):
    """Two -c for one id kept the last one without a word; --shuffle-seed -1 was blamed on the
    predictor ("raised ValueError")."""
    from predictors.ilvm.predictor import DEFAULT_CHECKPOINT

    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    a.write_bytes(Path(DEFAULT_CHECKPOINT).read_bytes())
    b.write_bytes(a.read_bytes())
    assert main(["evaluate", "-p", "ilvm-v0", "-c", f"ilvm-v0={a}", "-c", f"ilvm-v0={b}",
                 "--max-cases", "2"]) == 2
    assert "ilvm-v0 has a checkpoint already" in capsys.readouterr().err
    assert main(["evaluate", "-p", "constant-velocity-v0", "--shuffle-modes", "--shuffle-seed",
                 "-1", "--max-cases", "2"]) == 2
    assert "--shuffle-seed must be >= 0, got -1" in capsys.readouterr().err
