"""Fine-tuning (``thomas-env train --init CKPT``): the run starts from the checkpoint's weights
with a fresh optimizer and the schedule from epoch 1; a checkpoint of another architecture, a
missing or unreadable file and ``--init`` with ``--resume`` are refused with exit code 2; it
works under torchrun too."""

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

from predictors.ilvm import DEFAULT_CHECKPOINT as ILVM_CHECKPOINT
from predictors.thomas import DEFAULT_CHECKPOINT as THOMAS_CHECKPOINT
from thomas_env.cli import main

REPO = Path(__file__).resolve().parents[1]
LOSS_KEYS = ("loss", "heat", "traj", "sfde", "mode", "mfde")
TRAIN = ["train", "--predictor", "thomas-v0", "--max-scenes", "16", "--no-val", "--device",
         "cpu", "--threads", "1", "--quiet", "--seed", "3", "--batch-size", "4", "--json"]
STEPS_PER_EPOCH = 4  # 16 scenes, batch 4


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module", autouse=True)
def _shipped():
    for path in (THOMAS_CHECKPOINT, ILVM_CHECKPOINT):
        assert path.is_file(), f"shipped checkpoint {path} is missing"


def run_cli(args: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    threads = torch.get_num_threads()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main([str(a) for a in args])
    finally:
        torch.set_num_threads(threads)
    return code, out.getvalue(), err.getvalue()


def train_ok(args: list) -> tuple[dict, str]:
    code, stdout, stderr = run_cli(args)
    assert code == 0, stderr
    return json.loads(stdout), stderr


def load(path) -> dict:
    return torch.load(path, weights_only=True)


def fit_from(state_dict: dict, epochs: int) -> dict:
    """What --init must be: the default model with ``state_dict`` loaded, trained by
    :func:`predictors.common.training.fit` as a new run (no resume, fresh Adam)."""
    from predictors.common.endpoint import config_to_dict
    from predictors.common.features import training_features
    from predictors.common.training import TrainConfig, fit
    from predictors.thomas.config import ThomasConfig
    from predictors.thomas.model import ARCH, VERSION, ThomasModel
    from thomas_env.data import load_scenes

    scenes = list(load_scenes(None, split="train", max_cases=16))
    cfg = ThomasConfig()
    torch.manual_seed(3)
    model = ThomasModel(cfg)
    model.load_state_dict(state_dict)
    threads = torch.get_num_threads()
    try:
        result = fit(model, scenes,
                     make_features=lambda s, rng: training_features(s, cfg.features, rng,
                                                                    max_agents=8),
                     arch=ARCH, version=VERSION, model_config=config_to_dict(cfg),
                     config=TrainConfig(epochs=epochs, batch_size=4, seed=3, threads=1),
                     progress=False, log=lambda _m: None)
    finally:
        torch.set_num_threads(threads)
    return {"state_dict": model.state_dict(), "history": result.history}


@pytest.fixture(scope="module")
def finetuned(tmp_path_factory):
    out = tmp_path_factory.mktemp("finetune") / "ft.pt"
    summary, stderr = train_ok(TRAIN + ["--epochs", "2", "--init", THOMAS_CHECKPOINT,
                                        "--out", out])
    return {"summary": summary, "stderr": stderr, "ckpt": load(out)}


def test_init_from_the_shipped_checkpoint_fine_tunes_its_weights(finetuned):
    shipped = load(THOMAS_CHECKPOINT)
    ck = finetuned["ckpt"]
    assert ck["arch"] == shipped["arch"] == "thomas"
    # the shipped config, plus the fields added since at the values it loads with
    from predictors.thomas.config import ThomasConfig

    assert ThomasConfig.from_dict(ck["config"]) == ThomasConfig.from_dict(shipped["config"])
    assert ck["config"]["decoder"]["grid_origin"] == "corner"
    a, b = ck["state_dict"], shipped["state_dict"]
    assert a.keys() == b.keys()
    assert all(a[k].shape == b[k].shape and a[k].dtype == b[k].dtype for k in b)
    changed = [k for k in b if not torch.equal(a[k], b[k])]
    assert len(changed) == len(b)  # every parameter moved
    assert "initialised from the weights of" in finetuned["stderr"]
    assert ck["meta"]["init"] == str(THOMAS_CHECKPOINT)
    assert f"--init {THOMAS_CHECKPOINT}" in ck["meta"]["command"]
    # exactly the shipped weights trained as a new run: bit for bit
    ref = fit_from(b, epochs=2)
    for k in b:
        assert torch.equal(a[k], ref["state_dict"][k]), k
    for got, want in zip(finetuned["summary"]["history"], ref["history"], strict=True):
        for key in ("epoch", "lr", *LOSS_KEYS):
            assert got[key] == want[key], key


def test_init_starts_a_fresh_optimizer_and_schedule(finetuned, tmp_path):
    hist = finetuned["summary"]["history"]
    assert [h["epoch"] for h in hist] == [1, 2]
    assert [h["lr"] for h in hist] == [1e-3, 5e-4]  # 2 epochs: halved after the first
    ts = finetuned["ckpt"]["train_state"]
    assert ts["epoch"] == 2 and len(ts["history"]) == 2
    assert {int(s["step"]) for s in ts["optimizer"]["state"].values()} == {2 * STEPS_PER_EPOCH}
    # from a trained, resumable checkpoint (optimizer state and history inside): still fresh
    first = tmp_path / "first.pt"
    train_ok(TRAIN + ["--epochs", "1", "--out", first])
    assert int(next(iter(load(first)["train_state"]["optimizer"]["state"].values()))["step"]) \
        == STEPS_PER_EPOCH
    again = tmp_path / "again.pt"
    summary, _ = train_ok(TRAIN + ["--epochs", "1", "--init", first, "--out", again])
    assert [h["epoch"] for h in summary["history"]] == [1]  # not 2: a new run
    assert summary["history"][0]["lr"] == 1e-3
    ts = load(again)["train_state"]
    assert ts["epoch"] == 1 and len(ts["history"]) == 1
    assert {int(s["step"]) for s in ts["optimizer"]["state"].values()} == {STEPS_PER_EPOCH}


@pytest.mark.parametrize("other", ["ilvm", "garbage", "missing", "directory"])
def test_init_of_a_bad_checkpoint_exits_2_naming_the_problem(other, tmp_path):
    path = {"ilvm": ILVM_CHECKPOINT, "garbage": tmp_path / "garbage.pt",
            "missing": tmp_path / "nope.pt", "directory": tmp_path}[other]
    if other == "garbage":
        path.write_bytes(b"not a checkpoint at all")
    out = tmp_path / "never.pt"
    code, stdout, stderr = run_cli(TRAIN + ["--epochs", "1", "--init", path, "--out", out])
    assert code == 2 and stdout == ""
    assert "Traceback" not in stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("error: ")
    want = {"ilvm": ["'arch' is 'ilvm', expected 'thomas'", "another architecture"],
            "garbage": ["not a thomas-env checkpoint"],
            "missing": ["--init", "no such checkpoint file"],
            "directory": ["--init", "no such checkpoint file"]}[other]
    for part in want:
        assert part in last, last
    assert not out.exists()


def test_init_with_resume_is_refused(tmp_path):
    out = tmp_path / "never.pt"
    code, stdout, stderr = run_cli(TRAIN + ["--epochs", "1", "--init", THOMAS_CHECKPOINT,
                                            "--resume", THOMAS_CHECKPOINT, "--out", out])
    assert code == 2 and stdout == ""
    assert stderr.strip() == ("error: --init starts a new run from a checkpoint's weights, "
                              "--resume continues one: give one of them")
    assert not out.exists()
    # the same rule in Python, where fit sees both
    from predictors.common.training import training_runtime
    from predictors.thomas.train import train
    from thomas_env.errors import ConfigError
    from thomas_env.testing import synthetic_scene

    with training_runtime(init=str(THOMAS_CHECKPOINT)), \
            pytest.raises(ConfigError, match="give one of them"):
        train([synthetic_scene(num_agents=4, seed=0)], epochs=1, resume=THOMAS_CHECKPOINT,
              threads=1, progress=False, log=lambda _m: None)


SMALL = '{"encoder": {"hidden": 16}}'


def test_python_init_adopts_the_checkpoints_config(tmp_path):
    """``train(init=...)`` builds the model with the checkpoint's config."""
    from predictors.thomas.train import train
    from thomas_env.testing import synthetic_scene

    small = tmp_path / "small.pt"
    train_ok(TRAIN + ["--max-scenes", "4", "--epochs", "1", "--model-config", SMALL,
                      "--out", small])
    scenes = [synthetic_scene(num_agents=4, seed=i) for i in range(2)]
    out = tmp_path / "tuned.pt"
    train(scenes, epochs=1, init=small, out=out, batch_size=2, threads=1, progress=False,
          log=lambda _m: None)
    assert load(out)["config"]["encoder"]["hidden"] == 16


def test_cli_init_adopts_the_checkpoints_config(tmp_path):
    small = tmp_path / "small.pt"
    train_ok(TRAIN + ["--max-scenes", "4", "--epochs", "1", "--model-config", SMALL,
                      "--out", small])
    out = tmp_path / "tuned.pt"
    code, _, stderr = run_cli(TRAIN + ["--max-scenes", "4", "--epochs", "1", "--init", small,
                                       "--out", out])
    assert code == 0, stderr
    assert load(out)["config"]["encoder"]["hidden"] == 16


@pytest.mark.slow
@pytest.mark.skipif(not (torch.distributed.is_available()
                         and torch.distributed.is_gloo_available()),
                    reason="this torch has no torch.distributed with the gloo backend")
def test_init_under_torchrun(tmp_path):
    out, acc = tmp_path / "ddp.pt", tmp_path / "acc.pt"
    env = {k: v for k, v in os.environ.items()
           if k not in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")}
    env.update(OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(REPO)] + [p for p in [env.get("PYTHONPATH")]
                                                          if p]))
    args = [str(a) for a in TRAIN[1:] + ["--epochs", "1", "--init", THOMAS_CHECKPOINT]]
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone",
                        "--nproc_per_node", "2", "-m", "thomas_env", "train", *args,
                        "--out", str(out)],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1  # rank 0 alone prints the summary
    summary = json.loads(lines[0])
    assert summary["world_size"] == 2 and [h["epoch"] for h in summary["history"]] == [1]
    assert summary["history"][0]["world_size"] == 2
    assert r.stderr.count("initialised from the weights of") == 1
    ck = load(out)
    assert ck["meta"]["init"] == str(THOMAS_CHECKPOINT) and ck["meta"]["world_size"] == 2
    # both ranks started from the shipped weights: equal to one process accumulating two
    ref, _ = train_ok(TRAIN + ["--epochs", "1", "--init", THOMAS_CHECKPOINT,
                               "--accumulate", "2", "--out", acc])
    for key in ("lr", *LOSS_KEYS):
        assert summary["history"][0][key] == ref["history"][0][key], key
    a, b = ck["state_dict"], load(acc)["state_dict"]
    for k in b:
        assert torch.equal(a[k], b[k]), k


def test_resume_accepts_a_checkpoint_written_before_a_field_existed():
    """A run started before ``DecoderConfig.grid_origin`` existed resumes: its checkpoint lacks
    the key, which means the corner grid; any other value is a different model."""
    from predictors.common.training import _same_config
    from predictors.thomas.config import ThomasConfig
    from thomas_env.errors import CheckpointError

    now = ThomasConfig().to_dict()
    old = {k: (dict(v) if isinstance(v, dict) else v) for k, v in now.items()}
    del old["decoder"]["grid_origin"]
    _same_config(old, now, "old.pt")
    agent = ThomasConfig.from_dict({"decoder": {"grid_origin": "agent"}}).to_dict()
    with pytest.raises(CheckpointError, match="decoder.grid_origin"):
        _same_config(old, agent, "old.pt")
    with pytest.raises(CheckpointError, match="missing from the checkpoint"):
        del old["decoder"]["hidden"]
        _same_config(old, now, "old.pt")


def test_train_config_threads_default_is_the_machines():
    from predictors.common.training import TrainConfig
    from thomas_env.errors import ConfigError
    from thomas_env.threads import default_threads

    # a Python caller gets the command line's default, not a fixed 2 (4 threads of two
    # processes on a 2-core machine were measured 4.5x slower than 1 each)
    assert TrainConfig().threads == default_threads()
    assert TrainConfig(threads=3).threads == 3
    with pytest.raises(ConfigError, match="threads must be a positive integer"):
        TrainConfig(threads=-1)
