"""``thomas-env render [PATH] --case N --predictor ID --out FILE.png|.gif|.mp4``.

Draws case ``N`` of the scenes at ``PATH`` (default: the bundled validation data) with the
predictor's scene modes (each in its own colour, with its probability in the legend), the logged
future dashed, the fading history, the ego and the scored agents marked, collisions between
predicted agents, a scale bar, and optionally the track ids (``--ids``) and a predictor's
probability heatmap for one agent (``--heatmap AGENT``: THOMAS). ``.png`` writes the prediction
time; ``.gif`` / ``.mp4`` animate the whole episode with the prediction of every step:
log replay by default, or closed loop with ``--controlled all|ego`` (the controlled agents follow
the inverse-dynamics actions of their logged path through the env's dynamics). ``--json`` prints
one JSON object (output file, frames, scene id, the scored metrics of the first step).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from thomas_env.errors import ConfigError

MIN_SIZE = 64  # [px] smallest frame that still shows the scene
MAX_SIZE = 4096  # [px] a frame of 4096 x 4096 RGBA is 64 MB; larger ones only exhaust memory
SUFFIXES = (".png", ".gif", ".mp4")


def _heatmap(env, agent: str):
    """The predictor's heatmap of ``agent`` at the env's current step (for ``--heatmap``)."""
    from thomas_env.env import core

    fn = getattr(env.predictor, "heatmap", None)
    if fn is None:
        raise ConfigError(f"--heatmap: predictor {getattr(env.predictor, 'name', '?')} has no "
                          "heatmap (THOMAS-family predictors have one)")
    if agent not in env._index:
        ids = list(env._index)
        more = f" and {len(ids) - 12} more" if len(ids) > 12 else ""
        raise ConfigError(f"--heatmap: no agent {agent!r} in {env.scene.scene_id} (agents: "
                          f"{', '.join(ids[:12])}{more})")
    i = env._index[agent]
    out = dict(fn(core.snapshot(env.sim_state), i))
    out["agent"] = i
    return out


def _with_empty_step(scene):
    """``scene`` with one more step after its last, in which no agent is logged."""
    import dataclasses

    import numpy as np

    tr = scene.trajectory

    def pad(a):
        return np.concatenate([a, np.zeros((a.shape[0], 1), a.dtype)], axis=1)

    last = tr.timestamps_ms[-1:] if tr.timestamps_ms.size else np.zeros(1, tr.timestamps_ms.dtype)
    ts = np.concatenate([tr.timestamps_ms, last + round(scene.dt * 1000)])
    padded = dataclasses.replace(tr, x=pad(tr.x), y=pad(tr.y), yaw=pad(tr.yaw), vx=pad(tr.vx),
                                 vy=pad(tr.vy), valid=pad(tr.valid), timestamps_ms=ts)
    return dataclasses.replace(scene, trajectory=padded)


def render_case(path: str | None, case: int, predictor: str | None, out: Path, *,
                split: str = "val", future: bool = True, size: int = 640,
                max_frames: int | None = None, ids: bool = False,
                heatmap: str | None = None, controlled: str = "none") -> dict:
    """Render case ``case`` to ``out`` (``.png``, ``.gif`` or ``.mp4``); returns a summary."""
    from thomas_env.env.parallel_env import ThomasParallelEnv
    from thomas_env.viz import render_frame, save_frames

    suffix = out.suffix.lower()
    if suffix not in SUFFIXES:
        raise ConfigError(f"--out must end in {', '.join(SUFFIXES)}, got {out.name!r}")
    if not MIN_SIZE <= size <= MAX_SIZE:
        raise ConfigError(f"--size must be in {MIN_SIZE}..{MAX_SIZE} pixels, got {size}")
    if out.exists() and out.is_dir():
        raise ConfigError(f"--out {out} is a folder; give a .png, .gif or .mp4 file name")
    if max_frames is not None and max_frames < 1:
        raise ConfigError(f"--max-frames must be >= 1 (or left out for the whole episode), "
                          f"got {max_frames}")
    if suffix == ".mp4":
        from thomas_env.viz.scene import check_video_writer

        check_video_writer()  # before any frame is drawn
    if controlled not in ("none", "all", "ego"):
        raise ConfigError(f"--controlled must be none, all or ego, got {controlled!r}")
    if heatmap is not None and predictor is None:
        raise ConfigError("--heatmap needs a --predictor")
    from thomas_env.data import LoadReport, select_scenes

    report = LoadReport()
    scenes = select_scenes(None if path in (None, "", "default") else path, split=split,
                           report=report)
    if (missing := report.missing_map_note()) is not None:
        print(missing, file=sys.stderr, flush=True)
    if not 0 <= case < len(scenes):
        raise ConfigError(f"--case {case} is outside 0..{len(scenes) - 1}")
    if scenes[case].num_steps <= scenes[case].current_step + 1:
        # a test-split case holds the history only: the env needs a step after the current
        # one, so give it one in which no agent is logged (nothing of it is drawn)
        print("render: the case holds the history only (a test split): drawn without a "
              "logged future", file=sys.stderr, flush=True)
        scenes = list(scenes)
        scenes[case] = _with_empty_step(scenes[case])
    env = ThomasParallelEnv(scenes, predictor, split=split, controlled=controlled)
    env.reset(options={"scene": case})
    first_metrics = dict(env.last_metrics)
    frames = []
    scene = env.scene

    from thomas_env.viz.scene import episode_extent

    animate = suffix in (".gif", ".mp4")
    view = episode_extent(scene, env.sim_state.t, env.sim_state.controlled) if animate else None

    def grab():
        st = env.sim_state
        heat = None
        if heatmap is not None and st.valid[env._index.get(heatmap, 0), st.t]:
            heat = _heatmap(env, heatmap)
        frames.append(render_frame(st.to_scene(), st.t, prediction=env.last_prediction,
                                   controlled=st.controlled, show_future=future,
                                   future=scene, size=(size, size), show_ids=ids,
                                   heatmap=heat, extent=view,
                                   title=f"{scene.scene_id}  step {st.t}  "
                                         f"{predictor or 'no predictor'}"))

    if heatmap is not None:
        _heatmap(env, heatmap)  # a bad agent id fails before any drawing
    grab()
    if animate:
        while not env.episode_over and (max_frames is None or len(frames) < max_frames):
            env.step(env.expert_actions() if controlled != "none" else {})
            grab()
            print(f"\rrender: frame {len(frames)}", end="", file=sys.stderr, flush=True)
        print("", file=sys.stderr)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_frames(frames, out, fps=int(round(1.0 / scene.dt)))
    return {"out": str(out), "frames": len(frames), "scene": scene.scene_id, "case": case,
            "predictor": predictor, "controlled": controlled, "metrics": first_metrics}


def register(app: typer.Typer) -> None:
    @app.command("render")
    def render(
        path: str = typer.Argument(None, help="Scenes (file or folder); omit for the bundled "
                                   "default data."),
        case: int = typer.Option(0, "--case", help="Index of the case to draw."),
        predictor: str = typer.Option("constant-velocity-v0", "--predictor",
                                      help="Predictor id, or 'none'."),
        out: Path = typer.Option(Path("scene.png"), "--out", help="Output .png, .gif or .mp4."),
        split: str = typer.Option("val", "--split", help="Split of an INTERACTION root."),
        no_future: bool = typer.Option(False, "--no-future", help="Hide the logged future."),
        size: int = typer.Option(640, "--size", help="Frame size [px]."),
        ids: bool = typer.Option(False, "--ids", help="Write the track ids."),
        heatmap: str = typer.Option(None, "--heatmap",
                                    help="Track id whose probability heatmap is drawn "
                                         "(THOMAS predictors)."),
        controlled: str = typer.Option(
            "none", "--controlled",
            help="none (log replay) | all | ego: agents driven through the env's dynamics."),
        max_frames: int = typer.Option(None, "--max-frames", help="Stop animations here."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    ) -> None:
        """Draw a case (map, agents, history, predicted modes) to a PNG, GIF or MP4."""
        pred = None if predictor.lower() in ("none", "") else predictor
        res = render_case(path, case, pred, out, split=split, future=not no_future, size=size,
                          ids=ids, heatmap=heatmap, controlled=controlled,
                          max_frames=max_frames)
        if json_out:
            typer.echo(json.dumps(res))
        else:
            typer.echo(f"wrote {res['out']} ({res['frames']} frame(s) of {res['scene']})")
