"""Pictures worth looking at: legend with mode probabilities, a colour per mode, the heatmap
overlay, collisions, the fitted view, animations."""

from __future__ import annotations

import json

import numpy as np
import pytest

import thomas_env
from thomas_env.cli import main


@pytest.fixture(scope="module")
def roundabout():
    scenes = thomas_env.load_scenes(None, split="val")
    i = next(k for k, s in enumerate(scenes) if s.scene_id == "roundabout-v0/13")
    return i, scenes[i]


def _draw(scene, **kw):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from thomas_env.viz import draw_scene

    fig = Figure(figsize=(6, 6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    draw_scene(ax, scene, scene.current_step, **kw)
    return ax


def test_roundabout_frame_with_thomas_has_legend_colours_probabilities_and_heatmap(roundabout):
    import torch

    torch.set_num_threads(1)
    from matplotlib.collections import LineCollection, PolyCollection

    from thomas_env.datatypes import Snapshot
    from thomas_env.predictor import make_predictor

    _, scene = roundabout
    pred = make_predictor("thomas-v0")
    snap = Snapshot.from_scene(scene)
    p = pred.predict(snap)
    agent = int(np.flatnonzero(scene.agents.ids == "3")[0])
    heat = {**pred.heatmap(snap, agent), "agent": agent}
    assert heat["xy"].shape[1] == 2 and (heat["value"] > 0).all() and heat["size"].min() == 0.5
    ax = _draw(scene, prediction=p, show_future=True, heatmap=heat, show_ids=True)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    probs = sorted(np.asarray(p.probabilities), reverse=True)
    for k in range(6):
        assert labels[k] == f"mode {k + 1}: p = {probs[k]:.2f}"
    assert "heatmap of 3" in labels and "logged future" in labels
    mode_lines = [c for c in ax.collections if isinstance(c, LineCollection)
                  and c.get_linestyle()[0][1] is None and c.get_zorder() >= 5]
    colours = {tuple(np.round(c.get_colors()[0], 3)) for c in mode_lines}
    assert len(colours) == 6  # one colour per mode
    heat_polys = [c for c in ax.collections if isinstance(c, PolyCollection)
                  and c.get_zorder() == 2]
    assert heat_polys and len(heat_polys[0].get_paths()) > 10
    # the view fits the scored agents, not the whole map
    x0, x1 = ax.get_xlim()
    mx = np.concatenate([b[:, 0] for b in scene.lanes.left_bounds])
    assert (x1 - x0) < 0.8 * (mx.max() - mx.min())


def test_render_cli_with_heatmap_and_bad_agent(roundabout, tmp_path, capsys):
    i, _ = roundabout
    out = tmp_path / "r.png"
    assert main(["render", "--case", str(i), "--predictor", "thomas-v0", "--heatmap", "3",
                 "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == 1
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert main(["render", "--case", str(i), "--predictor", "thomas-v0", "--heatmap",
                 "nobody", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no agent 'nobody'" in err
    # the list of agents ends with "..." only when it is cut
    listed = err.split("(agents: ")[1].split(")")[0]
    assert listed.endswith("more") or not listed.endswith("...")
    assert main(["render", "--case", str(i), "--predictor", "constant-velocity-v0",
                 "--heatmap", "3", "--out", str(out)]) == 2
    assert "has no heatmap" in capsys.readouterr().err


def test_predicted_collisions_are_found_where_they_happen():
    from thomas_env.datatypes import JointPrediction
    from thomas_env.testing.synthetic import synthetic_scene
    from thomas_env.viz.scene import predicted_collisions

    sc = synthetic_scene(num_agents=3, seed=0)
    t = sc.current_step
    xy = np.repeat(np.stack([sc.trajectory.x[:, t], sc.trajectory.y[:, t]], -1)[:, None], 30, 1)
    xy = xy.copy()
    xy[1, 12:] = xy[0, 12:]  # agent 1 jumps onto agent 0 at step 12
    p = JointPrediction(trajectories=xy[None], probabilities=np.ones(1))
    hits = predicted_collisions(sc, t, p, np.ones(3, bool))
    assert (0, 0, 1, 12) in hits


def test_closed_loop_gif_and_mp4_without_imageio(tmp_path, capsys, monkeypatch):
    from PIL import Image

    out = tmp_path / "ep.gif"
    assert main(["render", "--case", "300", "--predictor", "kinematic-ctra-v0", "--controlled",
                 "all", "--max-frames", "5", "--out", str(out), "--size", "200"]) == 0
    im = Image.open(out)
    assert im.n_frames == 5 and im.size == (200, 200)
    import sys

    import thomas_env.viz as viz

    monkeypatch.setitem(sys.modules, "imageio", None)
    monkeypatch.setitem(sys.modules, "imageio.v2", None)
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    capsys.readouterr()
    drawn = []
    real = viz.render_frame
    monkeypatch.setattr(viz, "render_frame", lambda *a, **k: drawn.append(1) or real(*a, **k))
    assert main(["render", "--case", "300", "--max-frames", "2", "--out",
                 str(tmp_path / "ep.mp4"), "--size", "200"]) == 2
    assert "pip install 'thomas-env[video]'" in capsys.readouterr().err
    assert not drawn  # refused before drawing the frames it could not write
    # imageio without its ffmpeg plugin: refused early too
    from thomas_env.errors import ConfigError
    from thomas_env.viz.scene import check_video_writer

    monkeypatch.setitem(sys.modules, "imageio", type(sys)("imageio"))
    monkeypatch.setitem(sys.modules, "imageio.v2", type(sys)("imageio.v2"))
    with pytest.raises(ConfigError, match="imageio-ffmpeg"):
        check_video_writer()
    for bad in ("0", "-1"):
        assert main(["render", "--case", "300", "--max-frames", bad, "--out",
                     str(tmp_path / "x.gif")]) == 2
        assert "--max-frames must be >= 1" in capsys.readouterr().err


def test_the_video_extra_the_mp4_error_names_exists():
    """The .mp4 error says pip install 'thomas-env[video]': that extra must install imageio and
    its ffmpeg plugin (it did not exist, so the advice installed nothing)."""
    from pathlib import Path

    import tomllib

    meta = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    video = meta["project"]["optional-dependencies"]["video"]
    assert {d.split(">")[0].split("=")[0] for d in video} == {"imageio", "imageio-ffmpeg"}


def test_render_a_history_only_test_case(tmp_path, capsys):
    """A test-split case holds the history only; render crashed ('start step 9 leaves no step
    in a log of 10 steps') where a user wants to see the history and the predicted modes."""
    import dataclasses

    from PIL import Image

    from thomas_env.data import load_scenes, write_case_file, write_osm

    scenes = load_scenes(None, split="val", max_cases=2)[:1]
    scenes = [dataclasses.replace(s, trajectory=s.trajectory.slice_time(0, s.history_steps))
              for s in scenes]
    root = tmp_path / "root"
    (root / "maps").mkdir(parents=True)
    (root / "test_multi-agent").mkdir()
    name = scenes[0].source.scenario
    write_osm(scenes[0].lanes, root / "maps" / f"{name}.osm")
    write_case_file(scenes, root / "test_multi-agent" / f"{name}_obs.csv", kind="obs")
    out = tmp_path / "test.png"
    assert main(["render", str(root), "--split", "test", "--predictor", "constant-velocity-v0",
                 "--out", str(out)]) == 0
    assert "history only" in capsys.readouterr().err
    frame = np.asarray(Image.open(out).convert("RGB"))
    assert frame.shape[2] == 3 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 10


@pytest.mark.parametrize("step", [-1, 40, 2.0, True])
def test_render_frame_refuses_a_step_outside_the_scene(step):
    """Step -1 drew the last step without its history (numpy's negative index), 40 was an
    internal IndexError."""
    from thomas_env.errors import ConfigError
    from thomas_env.viz import render_frame

    sc = thomas_env.load_scenes(None, split="val", max_cases=1)[0]
    with pytest.raises(ConfigError, match=r"is not a step of scene .* \(0 \.\. 39\)"):
        render_frame(sc, step)


def test_heatmap_of_the_learned_samplers_is_their_backbones(roundabout, tmp_path, capsys):
    """--heatmap refused heatmap-learned-*, whose endpoints are drawn from THOMAS's heatmap."""
    from thomas_env.datatypes import Snapshot

    i, sc = roundabout
    learned = thomas_env.make_predictor("heatmap-learned-marginal-v0")
    snap = Snapshot.from_scene(sc)
    got = learned.heatmap(snap, 3)
    want = learned.model.thomas  # the frozen backbone
    from predictors.thomas.predictor import ThomasPredictor

    ref = ThomasPredictor(model=want).heatmap(snap, 3)
    assert all(np.array_equal(got[k], ref[k]) for k in ("xy", "value", "size"))
    out = tmp_path / "h.png"
    assert main(["render", "--case", str(i), "--predictor", "heatmap-learned-joint-v0",
                 "--heatmap", "3", "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == 1
