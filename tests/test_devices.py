"""Device and precision (:mod:`predictors.common.device`): the rules of ``--device`` and
``device=`` (auto is the CPU on this CPU-only torch, CUDA where there is none is an error and
never a silent fallback, ``cuda`` is ``cuda:LOCAL_RANK`` under torchrun), ``--precision``,
CPU training bit for bit equal to the loop without any runtime, bf16-mixed on the CPU, and
predictors that pickle (evaluation workers)."""

from __future__ import annotations

import contextlib
import io
import json
import pickle

import numpy as np
import pytest
import torch

import thomas_env
from predictors.common import device as devmod
from predictors.common.device import (
    announce,
    autocast_networks,
    check_precision,
    resolve_device,
)
from thomas_env.cli import main
from thomas_env.errors import ConfigError

NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(),
                             reason="these pin the rules on a machine without CUDA")
TRAIN = ["train", "--predictor", "thomas-v0", "--max-scenes", "16", "--epochs", "1",
         "--no-val", "--threads", "1", "--quiet", "--seed", "3", "--batch-size", "4", "--json"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(autouse=True)
def _no_torchrun_env(monkeypatch):
    for key in ("LOCAL_RANK", "RANK", "WORLD_SIZE"):
        monkeypatch.delenv(key, raising=False)


@pytest.fixture
def fake_cuda(monkeypatch):
    """Two visible GPUs, as far as the rules can tell (nothing is run on them)."""
    monkeypatch.setattr(devmod, "cuda_problem", lambda: None)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)


def run_cli(args: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    return code, out.getvalue(), err.getvalue()


# ------------------------------------------------------------------ resolve_device


@NO_CUDA
def test_auto_is_the_cpu_here_and_is_announced(capsys):
    for spec in ("auto", None, "AUTO", " cpu ", "cpu", torch.device("cpu")):
        assert resolve_device(spec) == torch.device("cpu"), spec
    assert resolve_device() == torch.device("cpu")
    announce(resolve_device("auto"), check_precision(None, torch.device("cpu")), "training")
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == "training: device cpu, precision 32\n"


@NO_CUDA
@pytest.mark.parametrize(("spec", "why"), [
    ("cuda", "built without CUDA|no CUDA device is visible"),
    ("cuda:0", "built without CUDA|no CUDA device is visible"),
    ("CUDA:1", "built without CUDA|no CUDA device is visible"),
    ("cuda:x", "the GPU index must be an integer"),
    ("cuda:-1", "the GPU index must be >= 0"),
    ("gpu", "choose one of auto, cpu, cuda, cuda:N"),
    ("", "choose one of auto, cpu, cuda, cuda:N"),
])
def test_unusable_or_unknown_devices_are_config_errors(spec, why):
    with pytest.raises(ConfigError, match=why) as e:
        resolve_device(spec)
    msg = str(e.value)
    assert "\n" not in msg and repr(spec.strip().lower()) in msg
    if "CUDA" in why:
        assert "--device cpu" in msg  # says what to pass instead


@NO_CUDA
def test_under_torchrun_local_rank_changes_nothing_without_cuda(monkeypatch):
    monkeypatch.setenv("LOCAL_RANK", "1")
    assert resolve_device("auto") == torch.device("cpu")
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(ConfigError, match="built without CUDA|no CUDA device"):
        resolve_device("cuda")
    monkeypatch.setenv("LOCAL_RANK", "one")
    with pytest.raises(ConfigError, match="LOCAL_RANK='one' is not an integer"):
        resolve_device("cuda")


def test_cuda_is_cuda_local_rank_under_torchrun(fake_cuda, monkeypatch):
    assert resolve_device("cuda") == torch.device("cuda", 0)  # the current device
    assert resolve_device("auto") == torch.device("cuda", 0)
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    monkeypatch.setenv("LOCAL_RANK", "1")
    assert resolve_device("cuda") == torch.device("cuda", 1)
    assert resolve_device("auto") == torch.device("cuda", 1)
    assert resolve_device("cuda:0") == torch.device("cuda", 0)  # an explicit index wins
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(ConfigError, match=r"GPU 2 does not exist \(2 visible, LOCAL_RANK=1\)"):
        resolve_device("cuda:2")
    monkeypatch.setenv("LOCAL_RANK", "3")
    with pytest.raises(ConfigError, match=r"GPU 3 does not exist \(2 visible, LOCAL_RANK=3\)"):
        resolve_device("cuda")
    monkeypatch.delenv("LOCAL_RANK")
    with pytest.raises(ConfigError, match=r"GPU 5 does not exist \(2 visible\)$"):
        resolve_device("cuda:5")


# ------------------------------------------------------------------ check_precision


def test_check_precision(monkeypatch):
    cpu = torch.device("cpu")
    assert check_precision(None, cpu) == "32"
    for p in ("32", "fp32", "float32", "32-true", " 32 "):
        assert check_precision(p, cpu) == "32", p
    assert check_precision("bf16-mixed", cpu) == "bf16-mixed"
    assert check_precision("BF16-Mixed", cpu) == "bf16-mixed"
    for bad in ("16-mixed", "fp16", "bf16", "64", ""):
        with pytest.raises(ConfigError, match="choose one of 32, bf16-mixed"):
            check_precision(bad, cpu)
    # a GPU without bfloat16 refuses bf16-mixed (and names itself)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *a, **k: "Tesla T4")
    with pytest.raises(ConfigError, match="Tesla T4 has no bfloat16 support"):
        check_precision("bf16-mixed", torch.device("cuda", 0))
    assert check_precision("32", torch.device("cuda", 0)) == "32"


# ------------------------------------------------------------------ thomas-env train


@NO_CUDA
@pytest.mark.parametrize(("args", "why"), [
    (["--device", "cuda"], "device 'cuda' asked for, but"),
    (["--device", "cuda:0"], "device 'cuda:0' asked for, but"),
    (["--device", "gpu"], "device 'gpu': choose one of"),
    (["--precision", "fp16"], "precision 'fp16': choose one of 32, bf16-mixed"),
])
def test_train_with_an_unusable_device_exits_2_with_one_line(args, why, tmp_path):
    out = tmp_path / "never.pt"
    code, stdout, stderr = run_cli(TRAIN + ["--out", str(out)] + args)
    assert code == 2
    assert stdout == ""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and why in lines[0]
    assert "Traceback" not in stderr
    assert not out.exists()  # refused before any training


@pytest.fixture(scope="module")
def reference():
    """The same run through :func:`predictors.common.training.fit` alone: no runtime, no
    command line, no device option (the loop as it was before devices existed)."""
    from predictors.common.endpoint import config_to_dict
    from predictors.common.features import training_features
    from predictors.common.training import TrainConfig, current_runtime, fit
    from predictors.thomas.config import ThomasConfig
    from predictors.thomas.model import ARCH, VERSION, ThomasModel
    from thomas_env.data import load_scenes

    assert current_runtime().device == "cpu" and not current_runtime().standard_features
    threads = torch.get_num_threads()
    scenes = list(load_scenes(None, split="train", max_cases=16))
    cfg = ThomasConfig()
    torch.manual_seed(3)
    model = ThomasModel(cfg)
    try:
        result = fit(model, scenes,
                     make_features=lambda s, rng: training_features(s, cfg.features, rng,
                                                                    max_agents=8),
                     arch=ARCH, version=VERSION, model_config=config_to_dict(cfg),
                     config=TrainConfig(epochs=1, batch_size=4, seed=3, threads=1),
                     progress=False, log=lambda _m: None)
    finally:
        torch.set_num_threads(threads)
    return {"state_dict": model.state_dict(), "history": result.history}


@NO_CUDA
@pytest.mark.parametrize("device", ["cpu", "auto"])
def test_cpu_training_equals_the_loop_without_runtime_bit_for_bit(device, reference,
                                                                    tmp_path):
    out = tmp_path / "cpu.pt"
    code, stdout, stderr = run_cli(TRAIN + ["--device", device, "--out", str(out)])
    assert code == 0, stderr
    summary = json.loads(stdout)
    assert summary["device"] == "cpu" and summary["precision"] == "32"
    assert summary["world_size"] == 1 and summary["accumulate"] == 1
    assert "training: device cpu, precision 32" in stderr
    ck = torch.load(out, weights_only=True)
    assert ck["meta"]["device"] == "cpu"
    ref = reference["state_dict"]
    assert ck["state_dict"].keys() == ref.keys()
    for key in ref:
        assert torch.equal(ck["state_dict"][key], ref[key]), key
    got, want = summary["history"][0], reference["history"][0]
    for key in ("lr", "loss", "heat", "traj", "sfde", "mode", "mfde"):
        assert got[key] == want[key], key


def test_bf16_mixed_training_on_the_cpu(reference, tmp_path):
    out = tmp_path / "bf16.pt"
    code, stdout, stderr = run_cli(TRAIN + ["--device", "cpu", "--precision", "bf16-mixed",
                                            "--out", str(out)])
    assert code == 0, stderr
    summary = json.loads(stdout)
    assert summary["precision"] == "bf16-mixed" and summary["device"] == "cpu"
    assert "training: device cpu, precision bf16-mixed" in stderr
    ck = torch.load(out, weights_only=True)
    assert ck["meta"]["precision"] == "bf16-mixed"
    # weights stay float32 (autocast, not a cast of the model) and finite
    ref = reference["state_dict"]
    for key, v in ck["state_dict"].items():
        assert v.dtype == ref[key].dtype and bool(torch.isfinite(v).all()), key
    assert any(not torch.equal(v, ref[key]) for key, v in ck["state_dict"].items())
    got, want = summary["history"][0], reference["history"][0]
    for key in ("loss", "heat", "sfde"):
        assert np.isfinite(got[key])
        assert got[key] == pytest.approx(want[key], rel=0.15), key  # the same run, roughly
    assert got["loss"] != want["loss"]  # bfloat16 did run


# ------------------------------------------------------------------ predictors


@pytest.fixture(scope="module")
def snapshots():
    from thomas_env.data import load_scenes
    from thomas_env.datatypes import Snapshot

    return [Snapshot.from_scene(s) for s in load_scenes(None, split="val", max_cases=3)]


@pytest.fixture(scope="module")
def fp32(snapshots):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        pred = thomas_env.make_predictor("thomas-v0", device="cpu")
        return pred, pred.predict_batch(snapshots)
    finally:
        torch.set_num_threads(threads)


def _same(a, b) -> bool:
    return all(np.array_equal(x.trajectories, y.trajectories)
               and np.array_equal(x.probabilities, y.probabilities)
               and np.array_equal(x.agent_valid, y.agent_valid) for x, y in zip(a, b, strict=True))


def test_bf16_mixed_inference_is_valid_and_close_to_float32(fp32, snapshots):
    _, want = fp32
    pred = thomas_env.make_predictor("thomas-v0", precision="bf16-mixed")
    assert pred.precision == "bf16-mixed" and pred.device == torch.device("cpu")
    got = pred.predict_batch(snapshots)
    assert not _same(got, want)  # autocast did run
    for g, w in zip(got, want, strict=True):
        assert g.trajectories.shape == w.trajectories.shape
        assert np.array_equal(g.agent_valid, w.agent_valid)
        assert np.isfinite(g.trajectories).all() and np.isfinite(g.probabilities).all()
        assert g.probabilities.sum() == pytest.approx(1.0, abs=1e-9)
        assert (g.probabilities >= 0).all()
        assert np.abs(g.probabilities - w.probabilities).max() < 0.02
        v = g.agent_valid
        gap = np.linalg.norm(g.trajectories[:, v] - w.trajectories[:, v], axis=-1)  # [m]
        assert gap.mean() < 1.0  # a sampled endpoint may move a cell; on average < 1 m
    # the model itself stays float32 and unpatched after the autocast passes
    assert all(p.dtype == torch.float32 for p in pred.model.parameters())
    assert all("forward" not in c.__dict__ for c in pred.model.children())
    with autocast_networks(pred.model, pred.device, "bf16-mixed"):
        assert all("forward" in c.__dict__ for c in pred.model.children())
    assert all("forward" not in c.__dict__ for c in pred.model.children())


@NO_CUDA
@pytest.mark.parametrize("device", ["cuda", "cuda:0", "cuda:x", "gpu"])
def test_a_predictor_on_an_unusable_device_is_a_config_error(device, fp32):
    with pytest.raises(ConfigError, match="device"):
        thomas_env.make_predictor("thomas-v0", device=device)
    from predictors.thomas import ThomasPredictor

    pred, _ = fp32
    with pytest.raises(ConfigError):
        ThomasPredictor(model=pred.model, device=device)
    with pytest.raises(ConfigError):
        thomas_env.make_predictor("thomas-v0", precision="fp16")


@NO_CUDA
def test_to_device_refusal_leaves_the_predictor_usable(snapshots, fp32):
    pred = thomas_env.make_predictor("thomas-v0")
    with pytest.raises(ConfigError, match="cuda"):
        pred.to_device("cuda")
    assert pred.device == torch.device("cpu") and pred.precision == "32"
    assert pred.to_device("auto") is pred and pred.device == torch.device("cpu")
    assert _same(pred.predict_batch(snapshots), fp32[1])


@pytest.mark.parametrize("precision", ["32", "bf16-mixed"])
def test_predictor_pickles_and_predicts_identically(precision, snapshots):
    pred = thomas_env.make_predictor("thomas-v0", device="cpu", precision=precision)
    before = pred.predict_batch(snapshots)
    clone = pickle.loads(pickle.dumps(pred))
    assert clone.device == torch.device("cpu") and clone.precision == precision
    assert clone.model is not pred.model
    assert _same(clone.predict_batch(snapshots), before)
    assert _same(pred.predict_batch(snapshots), before)  # the original is untouched
