"""Matplotlib rendering of scenes and predictions (headless: Agg canvas).

* :func:`render_frame` -- a scene at one step as an (H, W, 3) uint8 RGB array.
* :func:`draw_scene` -- the same on your own matplotlib axes.
* :func:`save_frames` -- ``.png`` (one frame) or animated ``.gif``.
* :func:`show_frame` / :func:`close_viewer` -- the ``render_mode="human"`` window.
"""

from thomas_env.viz.scene import (
    box_corners,
    close_viewer,
    draw_scene,
    render_frame,
    save_frames,
    show_frame,
)

__all__ = [
    "box_corners",
    "close_viewer",
    "draw_scene",
    "render_frame",
    "save_frames",
    "show_frame",
]
