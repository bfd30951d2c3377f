"""Matplotlib drawings of a scene at one step: map, agent boxes, history, predicted modes.

Headless by construction: frames are drawn on a :class:`matplotlib.figure.Figure` with the Agg
canvas (no pyplot, no display needed). Only the ``"human"`` window (:func:`show_frame`) uses
pyplot, and it draws nothing on non-interactive back-ends.

Colours: lanelets light grey with their centerlines dotted; controlled agents blue, background
agents grey, the case's ego (``interesting_agent``) orange; history as thin trails; each
predicted scene mode as lines coloured by its probability on the ``viridis`` map (darker = less
likely), with the line width growing with the probability; the logged future (when asked for)
dashed black.
"""

from __future__ import annotations

import numpy as np

from thomas_env.datatypes import JointPrediction, Scene

BACKGROUND_COLOUR = "#9e9e9e"
CONTROLLED_COLOUR = "#1f77b4"
EGO_COLOUR = "#ff7f0e"


def _extent(points: np.ndarray, margin: float = 10.0, min_size: float = 40.0):
    """Square (xmin, xmax, ymin, ymax) around ``points`` (N, 2) [m]."""
    if points.size == 0:
        return (-min_size / 2, min_size / 2, -min_size / 2, min_size / 2)
    xs, ys = points[:, 0], points[:, 1]
    cx, cy = 0.5 * (xs.min() + xs.max()), 0.5 * (ys.min() + ys.max())
    half = max(xs.max() - xs.min(), ys.max() - ys.min(), min_size) / 2 + margin
    return (cx - half, cx + half, cy - half, cy + half)


def _points_of_interest(scene: Scene, step: int, prediction, num_modes: int,
                        future: Scene | None) -> np.ndarray:
    """Agents present at ``step``, their drawn predictions and logged futures (N, 2)."""
    tr = scene.trajectory
    pres = tr.valid[:, step]
    if not pres.any():
        return np.stack([tr.x[tr.valid], tr.y[tr.valid]], -1)
    pts = [np.stack([tr.x[pres, step], tr.y[pres, step]], -1)]
    if prediction is not None:
        order = np.argsort(-np.asarray(prediction.probabilities), kind="stable")[:num_modes]
        ok = prediction.valid_agents & pres
        pts.append(prediction.trajectories[order][:, ok].reshape(-1, 2))
    if future is not None:
        ft = future.trajectory
        m = ft.valid[:, step:] & pres[:, None]
        pts.append(np.stack([ft.x[:, step:][m], ft.y[:, step:][m]], -1))
    return np.concatenate(pts, 0)


def box_corners(x, y, yaw, length, width) -> np.ndarray:
    """(N, 4, 2) corners [m] of boxes centred at (x, y) (N,) with heading ``yaw``."""
    x, y, yaw = (np.asarray(v, dtype=np.float64) for v in (x, y, yaw))
    hl, hw = 0.5 * np.asarray(length), 0.5 * np.asarray(width)
    c, s = np.cos(yaw), np.sin(yaw)
    lx = np.stack([hl, hl, -hl, -hl], -1)
    ly = np.stack([hw, -hw, -hw, hw], -1)
    return np.stack([x[:, None] + c[:, None] * lx - s[:, None] * ly,
                     y[:, None] + s[:, None] * lx + c[:, None] * ly], -1)


def draw_scene(
    ax,
    scene: Scene,
    step: int,
    *,
    prediction: JointPrediction | None = None,
    controlled: np.ndarray | None = None,
    num_modes: int = 6,
    history_steps: int = 10,
    show_future: bool = False,
    future: Scene | None = None,
    extent: tuple | None = None,
    title: str | None = None,
) -> None:
    """Draw ``scene`` at ``step`` on a matplotlib ``ax``.

    Args:
        ax: matplotlib axes.
        scene: the scene whose trajectory is drawn (simulated or logged).
        step: current step.
        prediction: joint prediction made at ``step`` (its top ``num_modes`` modes are drawn).
        controlled: (A,) bool, agents drawn in the controlled colour.
        num_modes: modes drawn, most likely first.
        history_steps: length of the history trails.
        show_future: also draw the logged future (dashed) from ``future`` (default ``scene``).
        extent: (xmin, xmax, ymin, ymax) [m]; default fits the agents present.
        title: axes title.
    """
    import matplotlib
    from matplotlib.collections import LineCollection, PolyCollection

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
    colours = np.where(ego, EGO_COLOUR, np.where(ctrl, CONTROLLED_COLOUR, BACKGROUND_COLOUR))

    # history trails
    lo = max(0, step - history_steps + 1)
    trails, tcol = [], []
    for i in np.flatnonzero(pres):
        v = tr.valid[i, lo: step + 1]
        if v.sum() >= 2:
            trails.append(np.stack([tr.x[i, lo: step + 1][v], tr.y[i, lo: step + 1][v]], -1))
            tcol.append(colours[i])
    if trails:
        ax.add_collection(LineCollection(trails, colors=tcol, linewidths=1.0, alpha=0.7,
                                         zorder=3))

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
                                             linewidths=0.8, alpha=0.6, zorder=4))

    # predicted modes, coloured by probability
    if prediction is not None:
        pr = np.asarray(prediction.probabilities, dtype=np.float64)
        order = np.argsort(-pr, kind="stable")[:num_modes]
        cmap = matplotlib.colormaps["viridis"]
        ok = prediction.valid_agents & pres
        for k in order[::-1]:  # most likely drawn last (on top)
            p = float(pr[k])
            segs = [np.concatenate([[[tr.x[i, step], tr.y[i, step]]],
                                    prediction.trajectories[k, i]], 0)
                    for i in np.flatnonzero(ok)]
            if segs:
                ax.add_collection(LineCollection(
                    segs, colors=[cmap(0.15 + 0.85 * p)], linewidths=0.8 + 2.2 * p,
                    alpha=0.35 + 0.65 * p, zorder=5))

    # boxes
    if pres.any():
        ag = scene.agents
        length = np.where(ag.size_valid & (ag.length > 0), ag.length, 1.0)
        width = np.where(ag.size_valid & (ag.width > 0), ag.width, 1.0)
        idx = np.flatnonzero(pres)
        corners = box_corners(tr.x[idx, step], tr.y[idx, step], tr.yaw[idx, step],
                              length[idx], width[idx])
        ax.add_collection(PolyCollection(list(corners), facecolors=list(colours[idx]),
                                         edgecolors="black", linewidths=0.6, alpha=0.9,
                                         zorder=6))
    if extent is None:
        extent = _extent(_points_of_interest(scene, step, prediction, num_modes,
                                             (future or scene) if show_future else None))
    x0, x1, y0, y1 = extent
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=8)


def render_frame(scene: Scene, step: int, *, size: tuple[int, int] = (480, 480), dpi: int = 80,
                 **kwargs) -> np.ndarray:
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
    ax = fig.add_axes((0.01, 0.01, 0.98, 0.94))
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


def save_frames(frames: list[np.ndarray], path, fps: int = 10) -> None:
    """Write frames as ``.png`` (the first frame) or an animated ``.gif`` (all frames)."""
    from pathlib import Path

    from PIL import Image

    p = Path(path)
    if p.suffix.lower() == ".gif":
        imgs = [Image.fromarray(f) for f in frames]
        imgs[0].save(p, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
    else:
        Image.fromarray(frames[0]).save(p)
