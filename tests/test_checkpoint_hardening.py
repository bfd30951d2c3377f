"""Checkpoints that cannot hurt the user, and predictor outputs of the wrong dtype (issue 10).

1. Every config field is checked (type, then range) before any tensor is allocated: tampered
   shipped checkpoints are refused with a short CheckpointError naming the file, the field
   path, the value and the allowed range; a config far too wide is refused without growing
   the process (measured in a subprocess).
2. Files that are not checkpoints give one clear line, never torch's advice to load them
   unsafely.
3. Predictions of integer / low-precision float dtypes are cast to float64 and scored; bool,
   complex and object arrays are refused naming the field.
"""

from __future__ import annotations

import copy
import datetime
import json
import math
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from predictors.ablations.collision_aware import CollisionAwareConfig
from predictors.ablations.learned_sampling import LearnedSamplingConfig
from predictors.ablations.scalar import ScalarConfig
from predictors.common.encoder import EncoderConfig
from predictors.common.features import FeatureConfig
from predictors.common.fields import ConfigFieldError, config_from_dict
from predictors.ilvm.config import ILVMConfig
from predictors.scene_transformer.model import SceneTransformerConfig
from predictors.thomas.conditional import ConditionalThomasConfig
from predictors.thomas.config import (
    DecoderConfig,
    LossConfig,
    RecombinationConfig,
    SamplerConfig,
    ThomasConfig,
)
from thomas_env import cli
from thomas_env.datatypes import JointPrediction
from thomas_env.errors import CheckpointError, ConfigError, PredictorError
from thomas_env.evaluation import EvaluationConfig, RunOptions, evaluate
from thomas_env.geometry import estimate_yaw
from thomas_env.metrics import MetricConfig
from thomas_env.predictor import make_predictor, predictor_from_function
from thomas_env.testing.synthetic import synthetic_scene

REPO = Path(__file__).resolve().parents[1]
SHIPPED = {
    "thomas-v0": REPO / "predictors/thomas/checkpoints/thomas-v0.pt",
    "ilvm-v0": REPO / "predictors/ilvm/checkpoints/ilvm-v0.pt",
    "scene-transformer-v0": REPO / "predictors/scene_transformer/checkpoints/"
                                   "scene-transformer-v0.pt",
    "scalar-marginal-v0": REPO / "predictors/ablations/checkpoints/scalar-marginal-v0.pt",
    "scalar-joint-v0": REPO / "predictors/ablations/checkpoints/scalar-joint-v0.pt",
    "heatmap-learned-marginal-v0": REPO / "predictors/ablations/checkpoints/"
                                          "heatmap-learned-marginal-v0.pt",
    "heatmap-learned-joint-v0": REPO / "predictors/ablations/checkpoints/"
                                       "heatmap-learned-joint-v0.pt",
    "thomas-conditional-v0": REPO / "predictors/thomas/checkpoints/thomas-conditional-v0.pt",
    "thomas-realistic-v0": REPO / "predictors/thomas/checkpoints/thomas-realistic-v0.pt",
    "ilvm-realistic-v0": REPO / "predictors/ilvm/checkpoints/ilvm-realistic-v0.pt",
    "scene-transformer-realistic-v0": REPO / "predictors/scene_transformer/checkpoints/"
                                             "scene-transformer-realistic-v0.pt",
    "thomas-realistic-v1": REPO / "predictors/thomas/checkpoints/thomas-realistic-v1.pt",
}
CONFIG_CLS = {
    "thomas-v0": ThomasConfig,
    "ilvm-v0": ILVMConfig,
    "scene-transformer-v0": SceneTransformerConfig,
    "scalar-marginal-v0": ScalarConfig,
    "scalar-joint-v0": ScalarConfig,
    "heatmap-learned-marginal-v0": LearnedSamplingConfig,
    "heatmap-learned-joint-v0": LearnedSamplingConfig,
    "thomas-conditional-v0": ConditionalThomasConfig,
    "thomas-realistic-v0": ThomasConfig,
    "ilvm-realistic-v0": ILVMConfig,
    "scene-transformer-realistic-v0": SceneTransformerConfig,
    "thomas-realistic-v1": ThomasConfig,
}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tampered(tmp_path: Path, pid: str, path: str, value, name: str = "tampered.pt") -> Path:
    """The shipped checkpoint of ``pid`` with config field ``path`` (dotted) set to ``value``."""
    ck = torch.load(SHIPPED[pid], map_location="cpu", weights_only=True)
    ck = copy.copy(ck)
    ck["config"] = copy.deepcopy(ck["config"])
    *parents, leaf = path.split(".")
    node = ck["config"]
    for p in parents:
        node = node[p]
    node[leaf] = value
    out = tmp_path / name
    torch.save(ck, out)
    return out


def assert_short(msg: str, *needles: str) -> None:
    """At most two lines, no torch advice to load unsafely, every needle present."""
    assert len(msg.splitlines()) <= 2, msg
    assert "weights_only" not in msg.lower() and "weights only" not in msg.lower(), msg
    for n in needles:
        assert n in msg, (n, msg)


# ------------------------------------------------------------------ 1. config fields

BAD_FIELDS = [
    # (predictor, field path, bad value, text of the allowed range)
    ("thomas-v0", "encoder.hidden", "64", "[1, 2048]"),
    ("thomas-v0", "encoder.hidden", -1, "[1, 2048]"),
    ("thomas-v0", "encoder.hidden", True, "[1, 2048]"),
    ("thomas-v0", "encoder.hidden", 64.0, "[1, 2048]"),
    ("thomas-v0", "encoder.heads", 0, "[1, 64]"),
    ("thomas-v0", "encoder.heads", 5, "divisor of hidden"),
    ("thomas-v0", "encoder.a2a_layers", 17, "[0, 16]"),
    ("thomas-v0", "decoder.heads", 3, "divisor of hidden"),
    ("thomas-v0", "decoder.coarse_res", 0.1, "at most 256 cells per side"),
    ("thomas-v0", "decoder.range_m", float("nan"), "(0, 2000]"),
    ("thomas-v0", "decoder.refine", [16, "64"], "integers in"),
    ("thomas-v0", "decoder.lane_geometry", 1, "True or False"),
    ("thomas-v0", "features.pos_scale", 0.0, "(0, 10000]"),
    ("thomas-v0", "features.lane_points", 1, "[2, 64]"),
    ("thomas-v0", "sampler.k", 0, "[1, 64]"),
    ("thomas-v0", "recombination.hard", 1, "True or False"),
    ("thomas-v0", "loss.heatmap", -1.0, "[0, 1000]"),
    ("thomas-v0", "traj_hidden", 0, "[1, 2048]"),
    ("ilvm-v0", "encoder.heads", 5, "divisor of hidden"),
    ("ilvm-v0", "interaction_layers", -1, "[0, 16]"),
    ("ilvm-v0", "latent", "16", "[1, 512]"),
    ("scene-transformer-v0", "futures", 2.5, "[1, 64]"),
    ("scene-transformer-v0", "heads", 0, "[1, 64]"),
    ("scalar-marginal-v0", "modes", "6", "[1, 64]"),
    ("scalar-joint-v0", "head_hidden", -128, "[1, 2048]"),
    ("heatmap-learned-marginal-v0", "thomas.encoder.hidden", -1, "[1, 2048]"),
    ("heatmap-learned-joint-v0", "hidden", 0, "[1, 2048]"),
]


@pytest.mark.parametrize(("pid", "field", "value", "allowed"), BAD_FIELDS,
                         ids=[f"{p}:{f}={v!r}" for p, f, v, _ in BAD_FIELDS])
def test_bad_config_field_is_refused_naming_file_field_value_and_range(tmp_path, pid, field,
                                                                       value, allowed):
    path = tampered(tmp_path, pid, field, value)
    with pytest.raises(CheckpointError) as info:
        make_predictor(pid, checkpoint=path)
    shown = repr(tuple(value)) if isinstance(value, list) else repr(value)
    assert_short(str(info.value), str(path), f"field {field} = {shown}", "allowed", allowed)


def test_config_that_does_not_match_the_parameters_is_refused_by_shape(tmp_path):
    path = tampered(tmp_path, "thomas-v0", "encoder.hidden", 128)
    with pytest.raises(CheckpointError) as info:
        make_predictor("thomas-v0", checkpoint=path)
    assert_short(str(info.value), str(path), "has shape", "model expects")


_RSS_SCRIPT = r"""
import json, resource, sys
# a ceiling on address space, so that a build that does allocate fails instead of swapping
resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
import torch
torch.set_num_threads(1)
from thomas_env.errors import CheckpointError
from thomas_env.predictor import make_predictor

make_predictor("thomas-v0")  # imports, one normal model: the baseline
from thomas_env.testing.memory import peak_rss_mib
before = int(peak_rss_mib() * 1024)  # VmHWM [kB]: ru_maxrss would carry the parent's peak
try:
    make_predictor("thomas-v0", checkpoint=sys.argv[1])
    error, message = None, ""
except Exception as e:
    error, message = type(e).__name__, str(e)
after = int(peak_rss_mib() * 1024)
print(json.dumps({"error": error, "message": message, "before_kb": before, "after_kb": after}))
"""


@pytest.mark.parametrize("hidden", [20000, 2048])
def test_wide_config_is_refused_before_any_large_allocation(tmp_path, hidden):
    """20000 is out of range (refused by the field check); 2048 is in range but does not
    match the file's parameters (refused by the shape check on the meta device). Neither may
    grow the process: the old code built the model first (gigabytes for 20000)."""
    path = tampered(tmp_path, "thomas-v0", "encoder.hidden", hidden)
    script = tmp_path / "rss.py"
    script.write_text(_RSS_SCRIPT)
    proc = subprocess.run([sys.executable, str(script), str(path)], capture_output=True,
                          text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["error"] == "CheckpointError", res
    assert_short(res["message"], str(path))
    if hidden == 20000:
        assert "encoder.hidden = 20000" in res["message"] and "[1, 2048]" in res["message"]
    else:
        assert "has shape" in res["message"]
    grew_mb = (res["after_kb"] - res["before_kb"]) / 1024
    assert grew_mb < 100, res
    assert res["after_kb"] / 1024 < 1024, res


def test_python_configs_run_the_same_checks():
    with pytest.raises(ConfigError, match=r"EncoderConfig field hidden = 20000 .*\[1, 2048\]"):
        EncoderConfig(hidden=20000)
    with pytest.raises(ConfigFieldError, match="is a bool, not an integer"):
        EncoderConfig(hidden=True)
    with pytest.raises(ConfigFieldError, match="heads = 3 does not divide hidden"):
        RecombinationConfig(heads=3)
    with pytest.raises(ConfigFieldError, match="rank_prior"):
        RecombinationConfig(rank_prior=float("inf"))
    with pytest.raises(ConfigFieldError, match="target_sigma"):
        DecoderConfig(target_sigma=0.0)
    with pytest.raises(ConfigFieldError, match="max_candidates"):
        SamplerConfig(max_candidates=10**6)
    with pytest.raises(ConfigFieldError, match="anchor"):
        LossConfig(anchor="0.2")
    with pytest.raises(ConfigFieldError, match="history_steps"):
        FeatureConfig(history_steps=0)
    with pytest.raises(ConfigFieldError, match="logvar_min"):
        ILVMConfig(logvar_min=7.0)
    with pytest.raises(ConfigFieldError, match="latent"):
        ILVMConfig(latent=512, samples=64, max_agents=1024)  # 2**25 fixed draws
    with pytest.raises(ConfigFieldError, match="heads"):
        SceneTransformerConfig(heads=3)
    with pytest.raises(ConfigFieldError, match="heading_min_dist"):
        CollisionAwareConfig(heading_min_dist=-1.0)
    with pytest.raises(ConfigFieldError, match="decoder.refine"):
        ThomasConfig().replace(decoder={"refine": (16, 64, 256, 1024)})  # 6144 cells per side
    # ints are numbers for float fields; lists become tuples
    d = DecoderConfig(range_m=32, coarse_res=8, refine=[4, 8])
    assert d.refine == (4, 8) and d.cells_per_side(0) == 4
    assert hash(d) == hash(DecoderConfig(range_m=32.0, coarse_res=8.0, refine=(4, 8)))


@pytest.mark.parametrize("pid", sorted(SHIPPED))
def test_every_shipped_config_passes_the_checks(pid):
    ck = torch.load(SHIPPED[pid], map_location="cpu", weights_only=True)
    cls = CONFIG_CLS[pid]
    cfg = config_from_dict(cls, ck["config"])
    assert isinstance(cfg, cls)
    assert config_from_dict(cls, json.loads(json.dumps(ck["config"]))) == cfg


def test_unknown_or_malformed_sections_name_the_path(tmp_path):
    path = tampered(tmp_path, "heatmap-learned-joint-v0", "thomas.decoder.zz", 1)
    with pytest.raises(CheckpointError) as info:
        make_predictor("heatmap-learned-joint-v0", checkpoint=path)
    assert_short(str(info.value), str(path), "thomas.decoder.zz")
    path = tampered(tmp_path, "ilvm-v0", "encoder", 64, name="section.pt")
    with pytest.raises(CheckpointError) as info:
        make_predictor("ilvm-v0", checkpoint=path)
    assert_short(str(info.value), str(path), "field encoder = 64", "not a dict")


# ------------------------------------------------------------------ 2. short errors


def _write_bad(kind: str, tmp_path: Path) -> Path:
    p = tmp_path / f"{kind}.pt"
    if kind == "garbage":
        p.write_bytes(b"not a checkpoint")
    elif kind == "empty":
        p.write_bytes(b"")
    elif kind == "truncated":
        data = SHIPPED["thomas-v0"].read_bytes()
        p.write_bytes(data[: len(data) // 2])
    elif kind == "zip":
        with zipfile.ZipFile(p, "w") as z:
            z.writestr("notes.txt", "hello")
    elif kind == "pickle":
        p.write_bytes(pickle.dumps({"state_dict": {}}, protocol=4))
    elif kind == "unsafe":
        torch.save({"arch": "thomas", "state_dict": {}, "when": datetime.date(2020, 1, 1)}, p)
    elif kind == "numpy":
        torch.save({"arch": "thomas", "state_dict": {"w": np.zeros(3)}}, p)
    elif kind == "list":
        torch.save([torch.zeros(2)], p)
    elif kind == "directory":
        p.mkdir()
    return p


BAD_FILES = {
    # kind: words the one-line message must hold
    "garbage": ("not a thomas-env checkpoint",),
    "empty": ("empty file",),
    "truncated": ("not a thomas-env checkpoint", "truncated"),
    "zip": ("not a thomas-env checkpoint", "not a torch.save file"),
    "pickle": ("not a thomas-env checkpoint",),
    "unsafe": ("not a thomas-env checkpoint", "objects the safe loader refuses", "datetime.date"),
    "numpy": ("not a thomas-env checkpoint", "objects the safe loader refuses", "numpy"),
    "list": ("not a thomas-env checkpoint", "a list, not a dict"),
    "directory": ("is a directory",),
}


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_unreadable_files_give_one_clear_line(tmp_path, kind):
    path = _write_bad(kind, tmp_path)
    with pytest.raises(CheckpointError) as info:
        make_predictor("thomas-v0", checkpoint=path)
    msg = str(info.value)
    assert len(msg.splitlines()) == 1, msg
    assert_short(msg, str(path), *BAD_FILES[kind])
    # the baselines share the loader
    with pytest.raises(CheckpointError) as info:
        make_predictor("scalar-joint-v0", checkpoint=path)
    assert_short(str(info.value), str(path), *BAD_FILES[kind])


@pytest.mark.parametrize("kind", ["unsafe", "garbage", "wide"])
def test_cli_prints_one_error_line_and_exits_2(tmp_path, capsys, kind):
    if kind == "wide":
        path = tampered(tmp_path, "thomas-v0", "encoder.hidden", "20000")
    else:
        path = _write_bad(kind, tmp_path)
    rc = cli.main(["evaluate", "-p", "thomas-v0", "-c", str(path), "--max-cases", "2",
                   "--json"])
    out, err = capsys.readouterr()
    assert rc == 2
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, err
    assert_short(errors[0], str(path))
    assert "Traceback" not in err and "weights_only" not in err.lower()
    assert out.strip() == ""


# ------------------------------------------------------------------ 3. prediction dtypes

SCENES = [synthetic_scene(num_agents=3, seed=i) for i in range(2)]
K1 = EvaluationConfig(metric=MetricConfig(k=1))
QUIET = RunOptions(progress=False)


def _hold_still(dtype, *, yaw_dtype=None, prob_dtype=None):
    """A predictor holding every agent at its (rounded) current position, in ``dtype``."""

    def fn(snap):
        xy = np.round(snap.current_xy)
        tr = np.broadcast_to(xy[None, :, None, :], (1, snap.num_agents, snap.future_steps, 2))
        tr = tr.astype(dtype)
        yaw = None
        if yaw_dtype is not None:
            yaw = np.zeros((1, snap.num_agents, snap.future_steps)).astype(yaw_dtype)
        probs = np.ones(1) if prob_dtype is None else np.ones(1).astype(prob_dtype)
        return JointPrediction(trajectories=tr, probabilities=probs, yaw=yaw)

    return predictor_from_function(fn, name=f"hold-{np.dtype(dtype).name}")


def _metrics(result) -> dict:
    (row,) = result.results
    return {k: v.tolist() for k, v in row.values.items()}


def test_integer_trajectories_are_cast_and_scored():
    ref = _metrics(evaluate([_hold_still(np.float64)], SCENES, K1, QUIET))
    assert ref and all(math.isfinite(x) for v in ref.values() for x in v)
    for dtype in (np.int64, np.int32, np.int16):
        got = _metrics(evaluate([_hold_still(dtype)], SCENES, K1, QUIET))
        assert got == ref, dtype
    for dtype in (np.float32, np.float16):
        got = _metrics(evaluate([_hold_still(dtype)], SCENES, K1, QUIET))
        assert got.keys() == ref.keys()
        assert all(math.isfinite(x) for v in got.values() for x in v)
    got = _metrics(evaluate([_hold_still(np.float64, yaw_dtype=np.int64,
                                         prob_dtype=np.int64)], SCENES, K1, QUIET))
    assert got.keys() == ref.keys()


@pytest.mark.parametrize(("field", "kw"), [
    ("trajectories", {"dtype": np.complex128}),
    ("trajectories", {"dtype": object}),
    ("trajectories", {"dtype": bool}),
    ("yaw", {"dtype": np.float64, "yaw_dtype": np.complex64}),
    ("probabilities", {"dtype": np.float64, "prob_dtype": bool}),
])
def test_non_real_arrays_are_refused_naming_the_field(field, kw):
    with pytest.raises(PredictorError) as info:
        evaluate([_hold_still(**kw)], SCENES, K1, QUIET)
    assert info.value.field == field
    assert "dtype" in str(info.value) and len(str(info.value).splitlines()) == 1


def test_joint_prediction_casts_on_construction_without_copying_float64():
    tr64 = np.zeros((1, 2, 3, 2))
    p = JointPrediction(trajectories=tr64, probabilities=np.ones(1))
    assert p.trajectories is tr64
    p = JointPrediction(trajectories=np.zeros((1, 2, 3, 2), np.int64),
                        probabilities=np.array([1]),
                        yaw=np.zeros((1, 2, 3), np.float32),
                        marginal_trajectories=np.zeros((2, 1, 3, 2), np.int8),
                        marginal_probabilities=np.ones((2, 1), np.float16))
    for name in ("trajectories", "probabilities", "yaw", "marginal_trajectories",
                 "marginal_probabilities"):
        assert getattr(p, name).dtype == np.float64, name
    p.validate(2, 3)


def test_estimate_yaw_accepts_integer_positions():
    xy = np.cumsum(np.ones((2, 5, 2), np.int64), axis=1)
    yaw = estimate_yaw(xy, current_yaw=np.zeros(2), current_xy=np.zeros((2, 2), np.int64))
    assert yaw.dtype == np.float64
    np.testing.assert_array_equal(yaw, estimate_yaw(xy.astype(np.float64),
                                                    current_yaw=np.zeros(2),
                                                    current_xy=np.zeros((2, 2))))
    np.testing.assert_allclose(yaw, np.pi / 4)
