"""``thomas-env bench NAME --quick --json``: each benchmark runs and reports both sides.

Smoke tests of the benchmark commands (structure and consistency of the figures, never
wall-clock limits: speed is what the benchmarks themselves print).
"""

from __future__ import annotations

import json
import math

import pytest

from thomas_env.cli import main


def _bench(name: str, capsys) -> dict:
    code = main(["bench", name, "--quick", "--json"])
    out = capsys.readouterr().out
    assert code == 0, out
    return json.loads(out)


def _positive(*values) -> None:
    for v in values:
        assert isinstance(v, (int, float)) and math.isfinite(v) and v > 0, values


def test_bench_unknown_name_is_a_clear_error(capsys):
    assert main(["bench", "no-such-bench"]) == 2
    assert "unknown benchmark" in capsys.readouterr().err


def test_bench_thomas_keys_and_linear_fit(capsys):
    r = _bench("thomas", capsys)
    for key in ("points_evaluated", "ms_32", "ms_128", "dense_ms_32", "dense_ms_128"):
        assert key in r
    assert r["points_evaluated"] == 1856
    assert r["dense_points"] == 384 * 384
    _positive(r["ms_32"], r["ms_128"], r["dense_ms_32"], r["per_agent_ms"])
    assert r["dense_ms_128"] is None  # --quick skips it
    assert r["ratio_128_32"] == pytest.approx(r["ms_128"] / r["ms_32"], rel=1e-2)
    # the fit passes through both timings (figures are rounded to 3 decimals)
    assert r["scene_ms"] + 32 * r["per_agent_ms"] == pytest.approx(r["ms_32"], abs=0.1)
    assert r["scene_ms"] + 128 * r["per_agent_ms"] == pytest.approx(r["ms_128"], abs=0.1)


def test_bench_metrics_compares_with_reference_in_same_run(capsys):
    r = _bench("metrics", capsys)
    assert "ratio_vs_box_kernel" in r and "metric_means" in r
    _positive(r["ratio_vs_box_kernel"])
    assert set(r["metric_means"]) >= {"minADE", "SMR", "SCR", "cSMR", "boxes:SCR"}


def test_bench_data_reports_ours_and_reference(capsys):
    r = _bench("data", capsys)
    for part in ("case_file", "osm"):
        assert part in r
        _positive(r[part]["speedup"])
    assert r["osm"]["lanelets"] == r["osm"]["reference_lanelets"]
    assert r["case_file"]["cases"] == r["case_file"]["reference_cases"]


@pytest.mark.slow
def test_bench_env_reports_ratio_vs_highway_env(capsys):
    pytest.importorskip("highway_env")
    r = _bench("env", capsys)
    _positive(r["ratio_vs_highway_env"]["log_replay"])
    assert "targets" in r


def test_bench_loop_structure():
    from thomas_env.bench import loop

    r = loop.run(quick=True, predictor="constant-velocity-v0")
    assert set(r["sizes"]) == {"1", "4", "16"}
    for n, d in r["sizes"].items():
        for side in ("batched", "separate"):
            assert d[side]["env_steps"] == int(n) * r["steps_per_size"]
            assert d[side]["env_steps_per_s"] > 0
        assert d["factor"] == pytest.approx(d["batched"]["env_steps_per_s"]
                                            / d["separate"]["env_steps_per_s"])
    assert r["factor_16"] == r["sizes"]["16"]["factor"] and r["device"] == "cpu"
    text = loop.format_result(r)
    assert "factor_16" in text and "batched" in text


@pytest.mark.parametrize("name", ["metrics", "data", "env", "loop", "thomas", "train", "gpu"])
def test_cli_options_bind_to_every_bench(name):
    """What ``thomas-env bench NAME`` passes, with its default options, is what the bench's
    ``run`` takes (``bench loop`` once got ``precision=`` it has no parameter for)."""
    import importlib
    import inspect

    from thomas_env.commands.bench import BENCHES, bench_kwargs

    assert name in BENCHES
    run = importlib.import_module(BENCHES[name]).run
    kwargs = bench_kwargs(name, run, quick=True, device=None, precision=None, data=None)
    inspect.signature(run).bind(**kwargs)
    takes = inspect.signature(run).parameters
    assert ("device" in kwargs) == ("device" in takes)
    if "device" in kwargs:
        assert kwargs["device"] == "cpu"  # auto, on a machine without CUDA in the tests
    if "precision" not in takes:
        from thomas_env.errors import ConfigError

        with pytest.raises(ConfigError, match="does not take --precision"):
            bench_kwargs(name, run, quick=True, device=None, precision="bf16-mixed", data=None)
