"""Distributed training (``torchrun --nproc_per_node 2 -m thomas_env train``, gloo on the CPU).

The schedule of :func:`predictors.common.training.fit` does not depend on how the global batch
is split: two processes equal one process with ``--accumulate 2``. That holds bit for bit
here, not just to a tolerance, and the tests pin it exactly: DDP averages the two ranks'
gradients as ``g0 / 2 + g1 / 2`` (a power-of-two scale and one commutative sum, both exact in
floating point), which is what backpropagating ``loss / 2`` of each micro-batch and
accumulating gives; the logged losses are float32 values summed in float64, exact for a few
steps. A run stopped after epoch 1 and resumed under torchrun also ends bit for bit where the
uninterrupted one does. Rank 0 alone writes the checkpoint, logs and prints the summary.

20 training scenes, batch 4, two ranks: steps of 8, 8 and 4 scenes, so the last, shorter step
(cut into two micro-batches of 2) is covered too. Each torchrun run takes ~10 s on two cores.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed

from thomas_env.cli import main

REPO = Path(__file__).resolve().parents[1]
LOSS_KEYS = ("loss", "heat", "traj", "sfde", "mode", "mfde")
COMMON = ["--predictor", "thomas-v0", "--max-scenes", "20", "--no-val", "--device", "cpu",
          "--threads", "1", "--quiet", "--seed", "3", "--batch-size", "4", "--json"]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (torch.distributed.is_available()
                            and torch.distributed.is_gloo_available()),
                       reason="this torch has no torch.distributed with the gloo backend"),
]

# Runs `thomas-env train` as `-m thomas_env` does (cli.entry), recording every checkpoint write with the
# rank that made it (the write itself is unchanged).
SPY = """\
import os, sys
from pathlib import Path
import predictors.common.training as tr

_save = tr.save_checkpoint

def _spy(path, **kw):
    with open(Path(os.environ["SPY_DIR"]) / f"rank{os.environ['RANK']}.txt", "a") as f:
        f.write(f"{path}\\n")
    return _save(path, **kw)

tr.save_checkpoint = _spy
# a rank whose interpreter tears down leaves a file: none should (cli.entry ends a process that
# started a process group with os._exit, see test_only_rank_0_writes...)
import atexit
atexit.register(lambda: (Path(os.environ["SPY_DIR"]) / f"teardown{os.environ['RANK']}.txt"
                         ).write_text("torn down"))
from thomas_env.cli import entry
entry()
"""


def _env() -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT",
                        "THOMAS_ENV_DEBUG")}
    env["OMP_NUM_THREADS"] = "1"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def torchrun(args: list[str], *, script: Path | None = None, env: dict | None = None):
    """``torchrun --standalone --nproc_per_node 2 -m thomas_env train ARGS`` (a free port:
    the standalone rendezvous binds localhost:0); ``script`` runs instead of the module."""
    target = [str(script)] if script is not None else ["-m", "thomas_env"]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
           "--nproc_per_node", "2", *target, "train", *args]
    r = subprocess.run(cmd, cwd=REPO, env={**_env(), **(env or {})}, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def one_json(stdout: str) -> dict:
    """The single JSON object of ``stdout`` (fails if there are more lines)."""
    lines = [ln for ln in stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one JSON line on stdout, got {len(lines)}: {stdout!r}"
    return json.loads(lines[0])


def load(path: Path) -> dict:
    return torch.load(path, weights_only=True)


def assert_same_weights(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def assert_same_losses(ha: list[dict], hb: list[dict]) -> None:
    assert [h["epoch"] for h in ha] == [h["epoch"] for h in hb]
    for x, y in zip(ha, hb, strict=True):
        assert x["lr"] == y["lr"]
        for key in LOSS_KEYS:
            assert x[key] == y[key], (x["epoch"], key, x[key], y[key])


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("ddp")


@pytest.fixture(scope="module")
def ddp_full(work):
    """Two processes, two epochs, uninterrupted."""
    out = work / "ddp.pt"
    r = torchrun(COMMON + ["--epochs", "2", "--out", str(out)])
    return {"summary": one_json(r.stdout), "stderr": r.stderr, "ckpt": load(out)}


@pytest.fixture(scope="module")
def accumulated(work):
    """One process (in this one), ``--accumulate 2``: the same global batch of 8."""
    out = work / "acc.pt"
    threads = torch.get_num_threads()
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
            code = main(["train", *COMMON, "--epochs", "2", "--accumulate", "2",
                         "--out", str(out)])
    finally:
        torch.set_num_threads(threads)
    assert code == 0
    return {"summary": one_json(buf.getvalue()), "ckpt": load(out)}


@pytest.fixture(scope="module")
def ddp_resumed(work):
    """Two processes: epoch 1 (checkpoint writes recorded per rank), then ``--resume`` for
    epoch 2 in a new torchrun."""
    spy_dir = work / "spy"
    spy_dir.mkdir()
    script = work / "spy_train.py"
    script.write_text(SPY)
    first = work / "first.pt"
    r1 = torchrun(COMMON + ["--epochs", "1", "--out", str(first)], script=script,
                  env={"SPY_DIR": str(spy_dir)})
    after_one = load(first)
    out = work / "resumed.pt"
    r2 = torchrun(COMMON + ["--epochs", "2", "--resume", str(first), "--out", str(out)])
    return {"first": one_json(r1.stdout), "first_ckpt": after_one, "spy": spy_dir,
            "summary": one_json(r2.stdout), "stderr": r2.stderr, "ckpt": load(out)}


def test_two_processes_equal_one_process_accumulating_two_bit_for_bit(ddp_full, accumulated):
    d, a = ddp_full["summary"], accumulated["summary"]
    assert (d["world_size"], d["accumulate"]) == (2, 1)
    assert (a["world_size"], a["accumulate"]) == (1, 2)
    assert d["device"] == a["device"] == "cpu" and d["precision"] == "32"
    assert len(d["history"]) == 2
    assert_same_losses(d["history"], a["history"])
    assert_same_losses(ddp_full["ckpt"]["train_state"]["history"],
                       accumulated["ckpt"]["train_state"]["history"])
    assert_same_weights(ddp_full["ckpt"]["state_dict"], accumulated["ckpt"]["state_dict"])
    # the optimizer took the same steps: Adam's moments agree too
    sa = ddp_full["ckpt"]["train_state"]["optimizer"]["state"]
    sb = accumulated["ckpt"]["train_state"]["optimizer"]["state"]
    assert sa.keys() == sb.keys()
    for i in sa:
        assert torch.equal(sa[i]["step"], sb[i]["step"]) and int(sa[i]["step"]) == 2 * 3
        assert torch.equal(sa[i]["exp_avg"], sb[i]["exp_avg"])
        assert torch.equal(sa[i]["exp_avg_sq"], sb[i]["exp_avg_sq"])
    for meta in (ddp_full["ckpt"]["meta"], accumulated["ckpt"]["meta"]):
        assert meta["global_batch"] == 8


def test_history_entries_carry_the_world_size(ddp_full, accumulated):
    for h in ddp_full["summary"]["history"] + ddp_full["ckpt"]["train_state"]["history"]:
        assert h["world_size"] == 2
    assert ddp_full["ckpt"]["meta"]["world_size"] == 2
    assert ddp_full["ckpt"]["meta"]["accumulate"] == 1
    assert all(h["world_size"] == 1 for h in accumulated["summary"]["history"])


def test_resumed_ddp_run_ends_where_the_uninterrupted_one_does_bit_for_bit(ddp_full,
                                                                          ddp_resumed):
    assert ddp_resumed["first_ckpt"]["train_state"]["epoch"] == 1
    assert "resumed from" in ddp_resumed["stderr"] and "after epoch 1" in ddp_resumed["stderr"]
    s = ddp_resumed["summary"]
    assert s["epochs"] == 2 and s["world_size"] == 2
    assert "differs" not in ddp_resumed["stderr"]  # same world size: no note
    assert_same_losses(s["history"], ddp_full["summary"]["history"])
    assert [h["world_size"] for h in s["history"]] == [2, 2]
    ck = ddp_resumed["ckpt"]
    assert ck["train_state"]["epoch"] == 2
    assert_same_weights(ck["state_dict"], ddp_full["ckpt"]["state_dict"])
    sa, sb = ck["train_state"]["optimizer"]["state"], ddp_full["ckpt"]["train_state"][
        "optimizer"]["state"]
    for i in sa:
        assert torch.equal(sa[i]["exp_avg_sq"], sb[i]["exp_avg_sq"])


def test_only_rank_0_writes_the_checkpoint_logs_and_prints_the_summary(ddp_full,
                                                                        ddp_resumed, work):
    writes = sorted(p.name for p in ddp_resumed["spy"].iterdir())
    # rank 1 never called save_checkpoint; and no rank went through the interpreter's
    # teardown (a teardownN.txt), where a finished run once aborted
    assert writes == ["rank0.txt"]
    assert (ddp_resumed["spy"] / "rank0.txt").read_text().splitlines() == [
        str(work / "first.pt")]  # once per epoch
    assert not list(work.glob("*.tmp"))
    # one JSON object on stdout (one_json checked it), one log line per epoch on stderr
    err = ddp_full["stderr"]
    assert err.count("training x 2 processes (torch.distributed): device cpu, "
                     "precision 32") == 1
    assert err.count("training thomas-v0 on 20 scenes") == 1
    for epoch in (1, 2):
        assert sum(ln.startswith(f"epoch {epoch} ") for ln in err.splitlines()) == 1
    assert ddp_full["summary"]["checkpoint"] == str(work / "ddp.pt")
