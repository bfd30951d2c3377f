"""Resumable evaluations (killed with SIGKILL halfway, resumed to the exact numbers) and the Ray
back-end on a local cluster (equal to the sequential back-end)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from thomas_env.cli import main
from thomas_env.data import load_scenes, spread_subset
from thomas_env.evaluation import EvaluationConfig, RunOptions, evaluate

REPO = Path(__file__).resolve().parents[1]


def _metrics(obj: dict) -> list:
    keys = ("minADE", "minFDE", "MR", "minSADE", "minSFDE", "SMR", "SCR", "cSMR", "cases")
    return [[r["predictor"]] + [r[k] for k in keys] for r in obj["results"]]


def _per_case(out: Path) -> dict:
    """case -> values and validity of every metric (timings left out)."""
    rows = {}
    for line in (out / "cases.jsonl").read_text().splitlines():
        rec = json.loads(line)
        rec.pop("ms", None)
        rec.pop("ms_per_case", None)
        rows[(rec.get("predictor"), rec.get("case"))] = rec
    return rows


def _cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "thomas_env", "evaluate", "-p", "thomas-v0", "-p",
            "kinematic-ctra-v0", "--max-cases", "96", "--batch-size", "4", "--threads", "1",
            "--no-progress", "--json", "--out", str(out), *extra]


def test_evaluate_killed_halfway_resumes_to_the_exact_numbers(tmp_path):
    full, cut = tmp_path / "full", tmp_path / "cut"
    ref = subprocess.run(_cmd(full), capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert ref.returncode == 0, ref.stderr
    # the same run, killed once a third of thomas-v0's cases are on disk
    proc = subprocess.Popen(_cmd(cut), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            cwd=tmp_path)
    log = cut / "run" / "0-thomas-v0.jsonl"
    t0 = time.time()
    while time.time() - t0 < 300:
        if log.is_file() and len(log.read_text().splitlines()) >= 32:
            break
        if proc.poll() is not None:
            pytest.fail(f"the run ended before it could be killed: {proc.stderr.read()}")
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    done = len(log.read_text().splitlines())
    assert 32 <= done < 96
    assert not (cut / "results.json").exists()
    # without --resume the unfinished run is not thrown away
    again = subprocess.run(_cmd(cut), capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert again.returncode == 2 and "--resume" in again.stderr
    res = subprocess.run(_cmd(cut, "--resume"), capture_output=True, text=True, timeout=600,
                         cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "resumed:" in res.stderr
    a, b = json.loads(ref.stdout), json.loads(res.stdout)
    assert _metrics(a) == _metrics(b)  # exactly, not approximately
    assert _per_case(full) == _per_case(cut)


def test_resume_refuses_another_configuration_and_force_starts_over(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["evaluate", "-p", "constant-velocity-v0", "--max-cases", "10", "--no-progress",
            "--json", "--out", str(out)]
    assert main(args) == 0
    capsys.readouterr()
    # a finished run is replaced by a new one without flags
    assert main(args) == 0
    capsys.readouterr()
    assert main(args + ["--k", "3", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "another configuration" in err and "config" in err
    # an unfinished run (the manifest says so) needs --resume or --force
    manifest = out / "run" / "manifest.json"
    m = json.loads(manifest.read_text())
    m["complete"] = False
    manifest.write_text(json.dumps(m))
    assert main(args) == 2
    assert "unfinished run" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0
    capsys.readouterr()
    assert main(["evaluate", "-p", "constant-velocity-v0", "--max-cases", "3", "--resume",
                 "--out", str(tmp_path / "nothing")]) == 2
    assert "no run to resume" in capsys.readouterr().err


def test_resume_in_python_reads_back_every_case(tmp_path):
    scenes = spread_subset(load_scenes(None, split="val"), 30)
    a = evaluate(["kinematic-ctra-v0"], scenes, EvaluationConfig(batch_size=7),
                 RunOptions(progress=False, out_dir=tmp_path))
    b = evaluate(["kinematic-ctra-v0"], scenes, EvaluationConfig(batch_size=5),
                 RunOptions(progress=False, out_dir=tmp_path, resume=True))
    assert b.settings["resumed_cases"] == 30
    for name, v in a.results[0].values.items():
        assert np.array_equal(v, b.results[0].values[name]), name


def _ray():
    ray = pytest.importorskip("ray")
    return ray


@pytest.fixture(scope="module")
def local_ray():
    ray = _ray()
    from thomas_env.evaluation.runner import ray_init

    ray_init(2)
    yield ray
    ray.shutdown()


@pytest.mark.parametrize("pid", ["constant-velocity-v0", "thomas-v0"])
def test_ray_backend_equals_sequential_on_the_bundled_val_split(local_ray, pid):
    import torch

    torch.set_num_threads(1)
    scenes = load_scenes(None, split="val")
    seq = evaluate([pid], scenes, run=RunOptions(progress=False, threads=1))
    ray = evaluate([pid], scenes,
                   run=RunOptions(progress=False, backend="ray", workers=2, threads=1))
    assert ray.settings["backend"] == "ray"
    a, b = seq.results[0], ray.results[0]
    assert a.case_ids == b.case_ids and a.num_modes == b.num_modes
    for name, v in a.values.items():
        assert np.array_equal(v, b.values[name]), name
        assert np.array_equal(a.valid[name], b.valid[name]), name


def test_ray_backend_from_the_cli(local_ray, capsys):
    code = main(["evaluate", "-p", "constant-velocity-v0", "--max-cases", "20", "--backend",
                 "ray", "--workers", "2", "--json", "--no-progress"])
    assert code == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["settings"]["backend"] == "ray" and obj["results"][0]["cases"] == 20


def test_more_ray_workers_than_the_cluster_has_cpus(local_ray, capsys):
    """Actors beyond the cluster's CPUs are never scheduled: the batches handed to them used to
    wait forever (--address to a smaller cluster). Only as many workers as CPUs start."""
    scenes = spread_subset(load_scenes(None, split="val"), 12)
    res = evaluate(["constant-velocity-v0"], scenes, EvaluationConfig(batch_size=2),
                   RunOptions(progress=False, backend="ray", workers=4, threads=1))
    assert res.results[0].num_cases == 12
    assert "the cluster has 2 CPU(s): 2 worker(s), not 4" in capsys.readouterr().err


def test_an_address_means_the_ray_backend():
    from thomas_env.errors import ConfigError

    assert RunOptions(address="auto", workers=2).resolved_backend == "ray"
    with pytest.raises(ConfigError, match="needs backend='ray'"):
        RunOptions(address="auto", workers=2, backend="process")


def test_an_unreachable_ray_address_fails_at_once_before_loading(capsys):
    """ray.init(address=...) to a port nothing listens on retried for minutes (over 200 s
    here) without an error; the address is now tried first and refused with a message."""
    import socket

    from thomas_env.errors import ConfigError
    from thomas_env.evaluation.runner import check_reachable

    with socket.socket() as s:  # a port that was free a moment ago: refused
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}"):
        with pytest.raises(ConfigError, match="cannot reach the Ray cluster at .*refused"):
            check_reachable(address)
    with pytest.raises(ConfigError, match="cannot reach the Ray cluster"):
        check_reachable("no-such-host.invalid:6379")
    with socket.socket() as server:  # something listens: passes
        server.bind(("127.0.0.1", 0))
        server.listen()
        check_reachable(f"127.0.0.1:{server.getsockname()[1]}")
        check_reachable(f"[127.0.0.1]:{server.getsockname()[1]}")
    check_reachable("auto")  # Ray finds it (or says there is none) itself
    check_reachable("local")
    check_reachable("anyscale://cluster:1")  # another scheme: left to Ray
    assert main(["evaluate", "-p", "constant-velocity-v0", "--max-cases", "2", "--address",
                 f"127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert "cannot reach the Ray cluster" in err and "loading" not in err


def test_process_workers_exit_when_the_evaluation_is_killed(tmp_path):
    """A parent killed with SIGKILL (or SIGTERM) cannot shut its pool down: the spawned
    workers lived on (holding the predictors, on a GPU a CUDA context). They now watch it."""
    import textwrap

    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent("""
        import multiprocessing as mp, sys, time
        from thomas_env.evaluation.runner import _exit_with_parent

        def child(parent):
            _exit_with_parent(parent, every=0.1)
            time.sleep(60)

        if __name__ == "__main__":
            import os
            p = mp.get_context("spawn").Process(target=child, args=(os.getpid(),))
            p.start()
            print(p.pid, flush=True)
            time.sleep(60)
    """))
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 10
        def gone() -> bool:  # exited (a zombie not yet reaped by PID 1 counts)
            try:
                stat = Path(f"/proc/{child}/stat").read_text()
            except FileNotFoundError:
                return True
            return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")

        while time.monotonic() < deadline:
            if gone():
                break
            time.sleep(0.1)
        else:
            os.kill(child, signal.SIGKILL)
            pytest.fail("the worker outlived its killed parent")
    finally:
        if parent.poll() is None:
            parent.kill()


def test_resume_refuses_changed_weights(tmp_path, capsys):
    """evaluate -c CKPT, interrupted, then resumed after CKPT changed (train --out rewrites it
    every epoch): the cases read back came from the old weights, the rest would come from the
    new ones. The manifest now holds the weights' hash."""
    import shutil

    ckpt = tmp_path / "w.pt"
    shutil.copy(_shipped("scene-transformer-v0"), ckpt)
    out = tmp_path / "run"
    args = ["evaluate", "-p", "scene-transformer-v0", "-c", str(ckpt), "--max-cases", "4",
            "--no-progress", "--json", "--out", str(out)]
    assert main(args) == 0
    capsys.readouterr()
    manifest = out / "run" / "manifest.json"
    m = json.loads(manifest.read_text())
    assert list(m["weights"].values())[0]
    m["complete"] = False  # as if it had been interrupted
    manifest.write_text(json.dumps(m))
    assert main(args + ["--resume"]) == 0  # same weights: resumes
    capsys.readouterr()
    m["complete"] = False
    manifest.write_text(json.dumps(m))
    with open(ckpt, "ab") as f:  # other bytes (torch.load ignores the trailing ones)
        f.write(b"\0")
    assert main(args + ["--resume"]) == 2
    err = capsys.readouterr().err
    assert "another configuration" in err and "weights" in err


def _shipped(pid: str) -> Path:
    """The shipped checkpoint file of ``pid`` (its spec names it relative to the repository)."""
    from thomas_env.predictor import predictor_spec

    path = Path(predictor_spec(pid).checkpoint)
    return path if path.is_absolute() else Path(__file__).resolve().parents[1] / path


def test_a_torn_last_line_is_cut_before_the_run_goes_on(tmp_path):
    """A kill can cut the last record in half; the resumed run appended right after it, so
    the next record was glued to the torn one and a second resume stopped reading there."""
    scenes = spread_subset(load_scenes(None, split="val"), 12)
    cfg = EvaluationConfig(batch_size=4)
    ref = evaluate(["kinematic-ctra-v0"], scenes, cfg, RunOptions(progress=False))
    evaluate(["kinematic-ctra-v0"], scenes, cfg, RunOptions(progress=False, out_dir=tmp_path))
    log = tmp_path / "run" / "0-kinematic-ctra-v0.jsonl"
    lines = log.read_text().splitlines(keepends=True)
    log.write_text("".join(lines[:4]) + lines[4][: len(lines[4]) // 2])  # 4 whole + a torn one
    manifest = tmp_path / "run" / "manifest.json"
    m = json.loads(manifest.read_text())
    m["complete"] = False
    manifest.write_text(json.dumps(m))
    res = evaluate(["kinematic-ctra-v0"], scenes, cfg,
                   RunOptions(progress=False, out_dir=tmp_path, resume=True))
    assert res.settings["resumed_cases"] == 4
    text = log.read_text()
    assert len(text.splitlines()) == 12 and all(json.loads(x) for x in text.splitlines())
    for name, v in ref.results[0].values.items():
        assert np.array_equal(v, res.results[0].values[name]), name


def test_a_new_run_in_the_same_out_drops_the_old_runs_case_files(tmp_path):
    scenes = spread_subset(load_scenes(None, split="val"), 4)
    evaluate(["kinematic-ctra-v0"], scenes, run=RunOptions(progress=False, out_dir=tmp_path))
    evaluate(["constant-velocity-v0"], scenes, run=RunOptions(progress=False, out_dir=tmp_path))
    assert sorted(f.name for f in (tmp_path / "run").glob("*.jsonl")) == [
        "0-constant-velocity-v0.jsonl"]
