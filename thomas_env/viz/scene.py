"""Matplotlib drawings of a scene at one step: map, agents, history, predicted scene modes.

Headless by construction: frames are drawn on a :class:`matplotlib.figure.Figure` with the Agg
canvas (no pyplot, no display needed). Only the ``"human"`` window (:func:`show_frame`) uses
pyplot, and it draws nothing on non-interactive back-ends.

What a frame shows:

* the lanelets (light grey, centerlines dotted) and a scale bar;
* agent boxes: the case's ego (``interesting_agent``) orange, controlled agents blue, the scored
  agents (``tracks_to_predict``) outlined thick, the others grey; track ids with ``show_ids``;
* the history of the last ``history_steps`` steps, fading into the past;
* the logged future, dashed black (``show_future``);
* each predicted scene mode in its own colour (most probable first), with its probability in the
  legend; where two predicted agents collide in a mode (the INTERPRET circle model, the metric's
  kernel), a red cross at the first colliding step;
* optionally a probability heatmap for one agent (``heatmap``: THOMAS's final heatmap cells,
  :meth:`predictors.thomas.ThomasPredictor.heatmap`), as in the paper's figures.

The view fits the agents of interest (the scored agents, the ego and the controlled agents, their
history, their logged future and the most probable mode), not the whole map or every far-flung
mode.
"""

from __future__ import annotations

import numpy as np

from thomas_env.datatypes import HISTORY_STEPS, NUM_MODES, JointPrediction, Scene
from thomas_env.errors import ConfigError

BACKGROUND_COLOUR = "#9e9e9e"
CONTROLLED_COLOUR = "#4fc3f7"
EGO_COLOUR = "#ff7f0e"
SCORED_EDGE = "#08306b"
COLLISION_COLOUR = "#d62728"
#: colours of the scene modes, most probable first (matplotlib's tab10 without orange, which
#: marks the ego, and without red, which marks collisions)
MODE_COLOURS = ("#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf",
                "#7f7f7f")


def _extent(points: np.ndarray, margin: float = 8.0, min_size: float = 30.0):
    """Square (xmin, xmax, ymin, ymax) around ``points`` (N, 2) [m]."""
    points = points[np.isfinite(points).all(axis=1)] if points.size else points
    if points.size == 0:
        return (-min_size / 2, min_size / 2, -min_size / 2, min_size / 2)
    xs, ys = points[:, 0], points[:, 1]
    cx, cy = 0.5 * (xs.min() + xs.max()), 0.5 * (ys.min() + ys.max())
    half = max(xs.max() - xs.min(), ys.max() - ys.min(), min_size) / 2 + margin
    return (cx - half, cx + half, cy - half, cy + half)


def _interest(scene: Scene, controlled) -> np.ndarray:
    """(A,) bool, the agents the view is fitted to: scored, ego, controlled (all agents when
    none is)."""
    m = scene.tracks_to_predict.astype(bool) | scene.interesting_agent.astype(bool)
    if controlled is not None:
        m = m | np.asarray(controlled, bool)
    return m if m.any() else np.ones(scene.num_agents, bool)


def _points_of_interest(scene: Scene, step: int, prediction, interest: np.ndarray,
                        history_steps: int, future: Scene | None) -> np.ndarray:
    """Current positions, history, logged future and most probable mode of the agents of
    ``interest`` present at ``step`` (N, 2)."""
    tr = scene.trajectory
    pres = tr.valid[:, step] & interest
    if not pres.any():
        pres = tr.valid[:, step]
    if not pres.any():
        return np.stack([tr.x[tr.valid], tr.y[tr.valid]], -1)
    lo = max(0, step - history_steps + 1)
    h = tr.valid[:, lo: step + 1] & pres[:, None]
    pts = [np.stack([tr.x[:, lo: step + 1][h], tr.y[:, lo: step + 1][h]], -1)]
    if prediction is not None:
        best = int(np.argmax(np.asarray(prediction.probabilities)))
        ok = prediction.valid_agents & pres
        pts.append(np.asarray(prediction.trajectories)[best][ok].reshape(-1, 2))
    if future is not None:
        ft = future.trajectory
        m = ft.valid[:, step:] & pres[:, None]
        pts.append(np.stack([ft.x[:, step:][m], ft.y[:, step:][m]], -1))
    return np.concatenate(pts, 0)


def episode_extent(scene: Scene, start: int, controlled=None, margin: float = 8.0,
                   min_size: float = 30.0) -> tuple:
    """One view for a whole animation from ``start``: the agents of interest over the rest of
    the log (so the frames do not jump)."""
    tr = scene.trajectory
    interest = _interest(scene, controlled) & tr.valid[:, start]
    m = tr.valid[:, start:] & interest[:, None]
    return _extent(np.stack([tr.x[:, start:][m], tr.y[:, start:][m]], -1), margin, min_size)


def box_corners(x, y, yaw, length, width) -> np.ndarray:
    """(N, 4, 2) corners [m] of boxes centred at (x, y) (N,) with heading ``yaw``."""
    x, y, yaw = (np.asarray(v, dtype=np.float64) for v in (x, y, yaw))
    hl, hw = 0.5 * np.asarray(length), 0.5 * np.asarray(width)
    c, s = np.cos(yaw), np.sin(yaw)
    lx = np.stack([hl, hl, -hl, -hl], -1)
    ly = np.stack([hw, -hw, -hw, hw], -1)
    return np.stack([x[:, None] + c[:, None] * lx - s[:, None] * ly,
                     y[:, None] + s[:, None] * lx + c[:, None] * ly], -1)


def _nice_length(span: float) -> float:
    """A round scale-bar length [m], about a fifth of ``span``."""
    target = span / 5.0
    for v in (1, 2, 5, 10, 20, 25, 50, 100, 200, 500, 1000):
        if v >= target:
            return float(v)
    return float(10 ** np.ceil(np.log10(target)))


def predicted_collisions(scene: Scene, step: int, prediction: JointPrediction,
                         agents: np.ndarray) -> list[tuple[int, int, int, int]]:
    """``(mode, i, j, t)``: pairs of ``agents`` (A,) bool that collide in a predicted mode, with
    the first colliding future step ``t`` (INTERPRET circles, as the SCR metric; headings from
    the prediction or the metrics' yaw estimate)."""
    from thomas_env.geometry.collision import circles_collide
    from thomas_env.geometry.yaw import estimate_yaw

    tr = scene.trajectory
    ag = scene.agents
    idx = np.flatnonzero(agents & prediction.valid_agents & tr.valid[:, step])
    if idx.size < 2:
        return []
    xy = np.asarray(prediction.trajectories)[:, idx]  # (L, n, T, 2)
    if prediction.yaw is not None:
        yaw = np.asarray(prediction.yaw)[:, idx]
    else:
        cur_xy = np.stack([tr.x[idx, step], tr.y[idx, step]], -1)
        yaw = estimate_yaw(xy, np.broadcast_to(tr.yaw[idx, step], xy.shape[:2]),
                           np.broadcast_to(cur_xy, xy.shape[:2] + (2,)), dt=scene.dt)
    sized = ag.size_valid[idx] & (ag.length[idx] > 0)
    length = np.where(sized, ag.length[idx], 0.5)
    width = np.where(sized, ag.width[idx], 0.5)
    out = []
    iu, ju = np.triu_indices(idx.size, 1)
    for k in range(xy.shape[0]):
        hit = circles_collide(xy[k, iu], yaw[k, iu], length[iu, None], width[iu, None],
                              xy[k, ju], yaw[k, ju], length[ju, None], width[ju, None])
        for p in np.flatnonzero(hit.any(axis=1)):
            out.append((k, int(idx[iu[p]]), int(idx[ju[p]]), int(np.argmax(hit[p]))))
    return out


def draw_scene(
    ax,
    scene: Scene,
    step: int,
    *,
    prediction: JointPrediction | None = None,
    controlled: np.ndarray | None = None,
    num_modes: int = NUM_MODES,
    history_steps: int = HISTORY_STEPS,
    show_future: bool = False,
    future: Scene | None = None,
    extent: tuple | None = None,
    title: str | None = None,
    show_ids: bool = False,
    heatmap: dict | None = None,
    collisions: bool = True,
    legend: bool = True,
    scale_bar: bool = True,
) -> None:
    """Draw ``scene`` at ``step`` on a matplotlib ``ax`` (see the module docstring).

    Args:
        ax: matplotlib axes.
        scene: the scene whose trajectory is drawn (simulated or logged).
        step: current step.
        prediction: joint prediction made at ``step`` (its top ``num_modes`` modes are drawn).
        controlled: (A,) bool, agents drawn in the controlled colour.
        num_modes: modes drawn, most likely first.
        history_steps: length of the history trails [steps].
        show_future: also draw the logged future (dashed) from ``future`` (default ``scene``).
        extent: (xmin, xmax, ymin, ymax) [m]; default fits the agents of interest.
        title: axes title.
        show_ids: write each present agent's track id beside its box.
        heatmap: ``{"xy": (P, 2) cell centres [m], "value": (P,), "size": (P,) cell sides [m],
            "agent": index}`` drawn under the agents (darker = more probable).
        collisions: mark collisions between predicted agents (red crosses).
        legend: the legend of modes (with probabilities), future, agents and collisions.
        scale_bar: a scale bar in the lower left corner.

    Raises:
        ConfigError: ``step`` is not one of the scene's steps ``0 .. num_steps - 1``.
    """
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or \
            not 0 <= int(step) < scene.num_steps:
        raise ConfigError(f"step {step!r} is not a step of scene {scene.scene_id!r} "
                          f"(0 .. {scene.num_steps - 1})")
    step = int(step)
    import matplotlib.colors as mcolors
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    tr = scene.trajectory
    lanes = scene.lanes
    if lanes.num_lanelets:
        polys = [np.concatenate([lb, rb[::-1]], 0)
                 for lb, rb in zip(lanes.left_bounds, lanes.right_bounds, strict=True)
                 if len(lb) + len(rb) >= 3]
        ax.add_collection(PolyCollection(polys, facecolors="#eeeeee", edgecolors="#c8c8c8",
                                         linewidths=0.5, zorder=0))
        ax.add_collection(LineCollection(list(lanes.centerlines), colors="#d0d0d0",
                                         linestyles=":", linewidths=0.6, zorder=1))
    a = scene.num_agents
    pres = tr.valid[:, step]
    ctrl = np.zeros(a, bool) if controlled is None else np.asarray(controlled, bool)
    ego = scene.interesting_agent.astype(bool)
    scored = scene.tracks_to_predict.astype(bool)
    colours = np.where(ego, EGO_COLOUR, np.where(ctrl, CONTROLLED_COLOUR, BACKGROUND_COLOUR))
    handles: list = []

    if heatmap is not None and len(heatmap.get("value", ())):
        import matplotlib

        v = np.asarray(heatmap["value"], dtype=np.float64)
        keep = v > v.max() * 0.1  # the far, almost-zero cells would tint the whole view
        xy, half = np.asarray(heatmap["xy"])[keep], 0.5 * np.asarray(heatmap["size"])[keep]
        v = v[keep] / v.max()
        sq = np.stack([xy + np.stack([-half, -half], -1), xy + np.stack([half, -half], -1),
                       xy + np.stack([half, half], -1), xy + np.stack([-half, half], -1)], 1)
        cmap = matplotlib.colormaps["Reds"]
        rgba = cmap(0.3 + 0.7 * v)
        rgba[:, 3] = 0.9 * v
        order = np.argsort(v)
        ax.add_collection(PolyCollection(list(sq[order]), facecolors=rgba[order],
                                         edgecolors="none", zorder=2))
        who = heatmap.get("agent")
        name = f" of {scene.agents.ids[who]}" if who is not None else ""
        handles.append(Patch(facecolor=cmap(0.8), alpha=0.7, label=f"heatmap{name}"))

    # history trails, fading into the past
    lo = max(0, step - history_steps + 1)
    segs, scol = [], []
    for i in np.flatnonzero(pres):
        v = tr.valid[i, lo: step + 1]
        pts = np.stack([tr.x[i, lo: step + 1], tr.y[i, lo: step + 1]], -1)
        for j in range(len(v) - 1):
            if v[j] and v[j + 1]:
                segs.append(pts[j: j + 2])
                age = (len(v) - 2 - j) / max(1, len(v) - 1)  # 0 = newest
                rgba = list(mcolors.to_rgba(colours[i]))
                rgba[3] = 0.9 * (1.0 - 0.85 * age)
                scol.append(rgba)
    if segs:
        ax.add_collection(LineCollection(segs, colors=scol, linewidths=1.6, zorder=3))

    # logged future
    if show_future:
        src = (future or scene).trajectory
        fut = []
        for i in np.flatnonzero(pres):
            v = src.valid[i, step:]
            if v.sum() >= 2:
                fut.append(np.stack([src.x[i, step:][v], src.y[i, step:][v]], -1))
        if fut:
            ax.add_collection(LineCollection(fut, colors="black", linestyles="--",
                                             linewidths=1.0, alpha=0.75, zorder=4))
            handles.append(Line2D([], [], color="black", ls="--", lw=1.0,
                                  label="logged future"))

    # predicted scene modes, one colour each, most probable on top
    if prediction is not None:
        pr = np.asarray(prediction.probabilities, dtype=np.float64)
        order = np.argsort(-pr, kind="stable")[:num_modes]
        ok = prediction.valid_agents & pres
        traj = np.asarray(prediction.trajectories)
        mode_handles = []
        for rank, k in enumerate(order):
            colour = MODE_COLOURS[rank % len(MODE_COLOURS)]
            lines = [np.concatenate([[[tr.x[i, step], tr.y[i, step]]], traj[k, i]], 0)
                     for i in np.flatnonzero(ok)]
            if lines:
                ax.add_collection(LineCollection(lines, colors=[colour],
                                                 linewidths=1.4 if rank else 2.0,
                                                 alpha=0.85, zorder=5 + (len(order) - rank) * 0.01))
                ends = traj[k, ok, -1]
                ax.scatter(ends[:, 0], ends[:, 1], s=9, color=colour, zorder=5.5)
            mode_handles.append(Line2D([], [], color=colour, lw=2.0,
                                       label=f"mode {rank + 1}: p = {pr[k]:.2f}"))
        handles = mode_handles + handles
        if collisions:
            hits = predicted_collisions(scene, step, prediction, scored | ego | ctrl)
            shown = [h for h in hits if h[0] in set(order.tolist())]
            if shown:
                pts = np.asarray([0.5 * (traj[k, i, t] + traj[k, j, t]) for k, i, j, t in shown])
                ax.scatter(pts[:, 0], pts[:, 1], marker="x", s=60, color=COLLISION_COLOUR,
                           linewidths=2.0, zorder=8)
                handles.append(Line2D([], [], marker="x", color=COLLISION_COLOUR, lw=0,
                                      markersize=7, markeredgewidth=2,
                                      label=f"predicted collision ({len(shown)})"))

    # boxes
    if pres.any():
        ag = scene.agents
        length = np.where(ag.size_valid & (ag.length > 0), ag.length, 1.0)
        width = np.where(ag.size_valid & (ag.width > 0), ag.width, 1.0)
        idx = np.flatnonzero(pres)
        corners = box_corners(tr.x[idx, step], tr.y[idx, step], tr.yaw[idx, step],
                              length[idx], width[idx])
        edge = np.where(scored[idx] | ego[idx], SCORED_EDGE, "#424242")
        lw = np.where(scored[idx] | ego[idx], 1.6, 0.6)
        ax.add_collection(PolyCollection(list(corners), facecolors=list(colours[idx]),
                                         edgecolors=list(edge), linewidths=list(lw), alpha=0.95,
                                         zorder=6))
        if show_ids:
            for i in idx:
                ax.annotate(str(ag.ids[i]), (tr.x[i, step], tr.y[i, step]), fontsize=6,
                            xytext=(3, 3), textcoords="offset points", zorder=9)
        if ego[idx].any():
            handles.append(Patch(facecolor=EGO_COLOUR, edgecolor=SCORED_EDGE, label="ego"))
        if (ctrl[idx] & ~ego[idx]).any():
            handles.append(Patch(facecolor=CONTROLLED_COLOUR, edgecolor="#424242",
                                 label="controlled"))
        if (scored[idx] & ~ego[idx]).any():
            handles.append(Patch(facecolor="white", edgecolor=SCORED_EDGE, lw=1.6,
                                 label="scored agent"))
    if extent is None:
        pts = _points_of_interest(scene, step, prediction, _interest(scene, ctrl),
                                  history_steps, (future or scene) if show_future else None)
        if heatmap is not None and len(heatmap.get("value", ())):
            hv = np.asarray(heatmap["value"])
            pts = np.concatenate([pts, np.asarray(heatmap["xy"])[hv >= 0.3 * hv.max()]], 0)
        extent = _extent(pts)
    x0, x1, y0, y1 = extent
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if scale_bar:
        bar = _nice_length(x1 - x0)
        bx, by = x0 + 0.04 * (x1 - x0), y0 + 0.05 * (y1 - y0)
        ax.plot([bx, bx + bar], [by, by], color="black", lw=2.5, zorder=10,
                solid_capstyle="butt")
        ax.text(bx + bar / 2, by + 0.015 * (y1 - y0), f"{bar:g} m", ha="center", va="bottom",
                fontsize=7, zorder=10)
    if legend and handles:
        ax.legend(handles=handles, loc="upper right", fontsize=6.5, framealpha=0.85)
    if title:
        ax.set_title(title, fontsize=8)


def render_frame(scene: Scene, step: int, *, size: tuple[int, int] = (640, 640),
                 dpi: int = 100, **kwargs) -> np.ndarray:
    """The scene at ``step`` as an (H, W, 3) uint8 RGB array (Agg canvas, no display).

    Args:
        scene, step: what to draw.
        size: (width, height) in pixels.
        dpi: resolution of the figure.
        **kwargs: passed to :func:`draw_scene`.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    w, h = size
    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.01, 0.01, 0.98, 0.95))
    draw_scene(ax, scene, step, **kwargs)
    canvas.draw()
    frame = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    fig.clear()
    return frame


def _interactive() -> bool:
    import matplotlib

    backend = str(matplotlib.get_backend()).lower()
    return backend not in ("agg", "pdf", "ps", "svg", "cairo", "pgf", "template") and \
        "inline" not in backend


def show_frame(frame: np.ndarray, viewer=None):
    """Show ``frame`` in a pyplot window (``render_mode="human"``); returns the viewer to pass
    back next time. On a non-interactive (headless) back-end nothing is shown."""
    if not _interactive():
        return viewer
    import matplotlib.pyplot as plt

    if viewer is None:
        fig, ax = plt.subplots()
        ax.set_axis_off()
        img = ax.imshow(frame)
        viewer = (fig, img)
    else:
        viewer[1].set_data(frame)
    viewer[0].canvas.draw_idle()
    plt.pause(0.001)
    return viewer


def close_viewer(viewer) -> None:
    """Close a window opened by :func:`show_frame`."""
    import matplotlib.pyplot as plt

    plt.close(viewer[0])


def check_video_writer() -> None:
    """Fail early where ``.mp4`` cannot be written (before frames are drawn for it).

    Raises:
        ConfigError: imageio is not installed (the ``video`` extra: imageio and its ffmpeg
            plugin imageio-ffmpeg).
    """
    from thomas_env.errors import ConfigError

    try:
        import imageio.v2  # noqa: F401
        import imageio_ffmpeg  # noqa: F401  (imageio's ffmpeg plugin, which writes .mp4)
    except ImportError:
        raise ConfigError("writing .mp4 needs imageio and imageio-ffmpeg: pip install "
                          "'thomas-env[video]' (or write a .gif)") from None


def save_frames(frames: list[np.ndarray], path, fps: int = 10) -> None:
    """Write frames as ``.png`` (the first frame), an animated ``.gif`` or an ``.mp4`` video
    (all frames; ``.mp4`` needs ``imageio`` with its ffmpeg plugin: ``pip install
    'thomas-env[video]'``)."""
    from pathlib import Path

    from PIL import Image

    from thomas_env.errors import ConfigError

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".gif":
        imgs = [Image.fromarray(f) for f in frames]
        imgs[0].save(p, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
    elif suffix == ".mp4":
        check_video_writer()
        import imageio.v2 as imageio

        try:
            with imageio.get_writer(p, fps=fps, codec="libx264", macro_block_size=16) as w:
                for f in frames:
                    w.append_data(f)
        except (ValueError, RuntimeError, OSError) as e:
            raise ConfigError(f"cannot write {p} ({e}); pip install imageio-ffmpeg, or write "
                              "a .gif") from None
    else:
        Image.fromarray(frames[0]).save(p)
