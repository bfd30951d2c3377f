"""Training-seed tables (``thomas-env seeds``, :mod:`thomas_env.evaluation.seeds`): the t
interval, the group syntax, seed-by-seed pairing read from the checkpoints, and the command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from thomas_env.cli import main
from thomas_env.errors import ConfigError
from thomas_env.evaluation.seeds import (
    SEED_METRICS,
    SeedGroup,
    _diff,
    checkpoint_seed,
    metric_bounds,
    parse_group,
    run_seed_table,
    seed_markdown,
    t95,
    t_interval,
)


def test_t_quantiles_match_the_student_t_distribution():
    # reference values of t(0.975, df) from any statistics table
    for df, t in [(1, 12.706), (2, 4.303), (10, 2.228), (30, 2.042), (40, 2.021), (60, 2.000),
                  (120, 1.980)]:
        assert t95(df) == pytest.approx(t, abs=1.5e-3), df
    with pytest.raises(ValueError):
        t95(0)


def test_t_interval_of_three_runs():
    iv = t_interval([1.0, 2.0, 3.0])  # sd 1: half width 4.303 / sqrt(3)
    assert iv["n"] == 3 and iv["mean"] == 2.0
    assert iv["high"] - 2.0 == pytest.approx(4.303 / math.sqrt(3))
    assert iv["low"] == pytest.approx(2.0 - 4.303 / math.sqrt(3))
    one = t_interval([5.0, float("nan")])  # NaN dropped: one run, no width
    assert one == {"mean": 5.0, "low": 5.0, "high": 5.0, "n": 1}
    assert t_interval([])["n"] == 0 and math.isnan(t_interval([])["mean"])


def test_intervals_are_cut_to_the_range_a_figure_can_take():
    # two runs of SMR 10 % and 20 %: the t interval is 15 +- 12.706 * 7.07 / 1.41 = -48.5 %
    # to 78.5 %, below 0 %; cut to [0, 1] it keeps its upper end and says it was cut
    raw = t_interval([0.10, 0.20])
    assert raw["low"] == pytest.approx(0.15 - 12.706 * 0.05) and "clipped" not in raw
    cut = t_interval([0.10, 0.20], metric_bounds("SMR"))
    assert cut["low"] == 0.0 and cut["high"] == raw["high"] and cut["clipped"] is True
    assert cut["mean"] == raw["mean"]
    hi = t_interval([0.90, 0.99], metric_bounds("SCR"))
    assert hi["high"] == 1.0 and hi["low"] > 0.0 and hi["clipped"]
    # a narrow interval inside the range is left alone
    assert "clipped" not in t_interval([0.50, 0.51], metric_bounds("MR"))
    # differences of rates lie in [-1, 1]; minSFDE >= 0, its differences unbounded
    assert metric_bounds("SMR", difference=True) == (-1.0, 1.0)
    assert metric_bounds("minADE") is None  # not a seed-table figure: never cut as a rate
    assert t_interval([1.0, 9.0], metric_bounds("minSFDE"))["low"] == 0.0
    free = t_interval([-1.0, 9.0], metric_bounds("minSFDE", difference=True))
    assert "clipped" not in free and free["low"] < -40


def test_seed_markdown_and_json_never_show_a_rate_outside_its_range():
    runs = [{"seed": s, "checkpoint": None, "SMR": v, "minSFDE": 1.0 + v, "cSMR": v,
             "SCR": 0.0, "MR": v} for s, v in ((0, 0.10), (1, 0.20))]
    other = [{"seed": s, "checkpoint": None, "SMR": v, "minSFDE": 1.0, "cSMR": v,
              "SCR": 0.0, "MR": v} for s, v in ((0, 0.90), (1, 0.95))]
    groups = {}
    for name, rr in (("a", runs), ("b", other)):
        groups[name] = {"runs": rr, **{m: t_interval([r[m] for r in rr], metric_bounds(m))
                                       for m in SEED_METRICS}}
    table = {"metrics": list(SEED_METRICS), "k": 6, "datasets": {"x": {
        "cases": 3, "groups": groups, "diffs": {"a - b": _diff(runs, other)}}}}
    for g in groups.values():
        for m in SEED_METRICS:
            if m != "minSFDE":
                assert 0.0 <= g[m]["low"] <= g[m]["high"] <= 1.0, (m, g[m])
    for m in SEED_METRICS:
        if m != "minSFDE":
            d = table["datasets"]["x"]["diffs"]["a - b"][m]
            assert -1.0 <= d["low"] <= d["high"] <= 1.0
    md = seed_markdown(table)
    assert "[0.0, " in md and "cut to the range" in md
    assert "-" + "48.5" not in md


def _ckpt(tmp_path, name, seed):
    """The shipped ilvm-v0 weights saved as a training run of ``seed``."""
    from predictors.ilvm.predictor import DEFAULT_CHECKPOINT

    ck = torch.load(DEFAULT_CHECKPOINT, map_location="cpu", weights_only=False)
    meta = dict(ck.get("meta") or {})
    meta["train_config"] = dict(meta.get("train_config") or {}, seed=seed)
    ck["meta"] = meta
    path = tmp_path / name
    torch.save(ck, path)
    return str(path)


def test_group_syntax(tmp_path):
    a = _ckpt(tmp_path, "a-s1.pt", 1)
    _ckpt(tmp_path, "a-s0.pt", 0)
    assert parse_group("constant-velocity-v0") == SeedGroup(
        "constant-velocity-v0", "constant-velocity-v0")
    assert parse_group("cv=constant-velocity-v0") == SeedGroup("cv", "constant-velocity-v0")
    g = parse_group(f"ilvm-v0={tmp_path}/a-s*.pt")
    assert g.name == "ilvm-v0" and g.checkpoints == (str(tmp_path / "a-s0.pt"), a)
    assert parse_group(f"mine=ilvm-v0={a}").name == "mine"
    assert checkpoint_seed(a) == 1
    for bad, msg in [("nope-v0", "unknown predictor"), (f"ilvm-v0={tmp_path}/x*.pt", "matches"),
                     (f"ilvm-v0={tmp_path}", "folder"), ("a==b", "write"),
                     ("a=b=c=d", "write")]:
        with pytest.raises(ConfigError, match=msg):
            parse_group(bad)
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    with pytest.raises(ConfigError, match="not a readable checkpoint"):
        checkpoint_seed(str(tmp_path / "junk.pt"))


def test_differences_pair_runs_by_seed_not_by_file_order():
    ra = [{"seed": 0, "SMR": 0.30}, {"seed": 1, "SMR": 0.50}]
    rb = [{"seed": 1, "SMR": 0.40}, {"seed": 0, "SMR": 0.20}]
    for r in ra + rb:
        r.update({m: 0.0 for m in ("minSFDE", "cSMR", "SCR", "MR")})
    d = _diff(ra, rb)
    assert d["pairs"] == 2
    assert d["SMR"]["mean"] == pytest.approx(0.1)
    assert d["SMR"]["high"] - d["SMR"]["low"] == pytest.approx(0.0, abs=1e-12)  # 0.1 both
    # a single run on one side (a deterministic baseline) is subtracted from every run
    single = _diff(ra, [{"seed": None, "SMR": 0.25, "minSFDE": 0, "cSMR": 0, "SCR": 0, "MR": 0}])
    assert single["pairs"] == 2 and single["SMR"]["mean"] == pytest.approx(0.15)
    none = _diff(ra, [dict(rb[0], seed=7), dict(rb[1], seed=8)])
    assert none["note"] == "no common seeds" and none["SMR"]["n"] == 0


def test_seed_table_scores_every_run(tmp_path):
    from thomas_env.data import select_scenes

    _ckpt(tmp_path, "r-s3.pt", 3)
    _ckpt(tmp_path, "r-s4.pt", 4)
    scenes = select_scenes(split="val", max_cases=6)
    groups = [parse_group(f"ilvm=ilvm-v0={tmp_path}/r-s*.pt"), parse_group("constant-velocity-v0")]
    table = run_seed_table(groups, {"val": scenes}, real=True,
                           diffs=[("ilvm", "constant-velocity-v0")])
    assert set(table["datasets"]) == {"val", "real windows"}
    for ds in table["datasets"].values():
        runs = ds["groups"]["ilvm"]["runs"]
        assert [r["seed"] for r in runs] == [3, 4]
        # the same weights twice: identical figures, an interval of zero width
        assert runs[0]["SMR"] == runs[1]["SMR"]
        iv = ds["groups"]["ilvm"]["SMR"]
        assert iv["n"] == 2 and iv["low"] == pytest.approx(iv["high"])
        cv = ds["groups"]["constant-velocity-v0"]
        assert cv["SMR"]["n"] == 1 and cv["runs"][0]["seed"] is None
        d = ds["diffs"]["ilvm - constant-velocity-v0"]
        assert d["SMR"]["mean"] == pytest.approx(iv["mean"] - cv["SMR"]["mean"])
    assert "standing_moved_share" in table["datasets"]["real windows"]["groups"]["ilvm"]
    assert table["datasets"]["real windows"]["cases"] == 8
    md = seed_markdown(table)
    assert "| ilvm | 2 |" in md and "standing moved" in md and "ilvm - constant-velocity-v0" in md
    with pytest.raises(ConfigError, match="differ"):
        run_seed_table([groups[1], groups[1]], {"val": scenes})
    with pytest.raises(ConfigError, match="not a group"):
        run_seed_table(groups, {"val": scenes}, diffs=[("ilvm", "ctra")])


def test_seeds_command_json_and_out(tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["seeds", "constant-velocity-v0", "kinematic-ctra-v0", "--max-cases", "4",
               "--no-real", "--diff", "kinematic-ctra-v0,constant-velocity-v0", "--json",
               "--no-progress", "--out", str(out)])
    assert rc == 0
    got = json.loads(capsys.readouterr().out)
    ds = got["datasets"]["bundled val"]
    assert ds["cases"] == 4 and list(ds["groups"]) == ["constant-velocity-v0",
                                                       "kinematic-ctra-v0"]
    assert np.isfinite(ds["groups"]["kinematic-ctra-v0"]["SMR"]["mean"])
    assert json.loads((out / "seeds.json").read_text())["k"] == 6
    assert "bundled val" in (out / "seeds.md").read_text()
    assert main(["seeds", "constant-velocity-v0", "--diff", "x"]) == 2
    assert "write A,B" in capsys.readouterr().err
    assert main(["seeds", "nope-v0"]) == 2
    assert main(["seeds", "constant-velocity-v0", "--no-bundled", "--no-real"]) == 2
    assert "nothing to score" in capsys.readouterr().err


def test_checkpoints_for_a_predictor_without_weights_are_a_clear_error(tmp_path):
    """seeds "constant-velocity-v0=runs/*.pt" was an internal error (TypeError: unexpected
    keyword argument 'checkpoint'); evaluate said it has no weights to load."""
    from thomas_env.evaluation.seeds import _runs

    a = _ckpt(tmp_path, "a-s0.pt", 0)
    with pytest.raises(ConfigError, match="constant-velocity-v0 has no weights to load"):
        _runs(parse_group(f"constant-velocity-v0={a}"), threads=1)
