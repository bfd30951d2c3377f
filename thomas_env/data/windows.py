"""Cut a long logged scene into INTERACTION-style cases: sliding windows of history + future.

An Argoverse 2 scenario is 11 s (110 steps at 10 Hz, 5 s of history); INTERACTION cases are 4 s
(10 history + 30 future steps). :func:`sliding_windows` cuts any scene into such cases so that
models trained on INTERACTION-style data can be checked on it, as the benchmark's real-traffic
check does with the one real Argoverse 2 scenario shipped with the package
(:func:`real_check_scenes`).

Rules (the same as for recorded INTERACTION track files,
:func:`thomas_env.data.interaction.read_track_files`):

* windows start every ``stride`` steps; a window keeps the agents present at its last history
  step (others are left out of that window);
* ``tracks_to_predict``: agents present at the last history step and the final step that are
  not pedestrians/bicycles; a window with fewer than ``min_targets`` such agents is no case;
* ``interesting_agent``: none (as INTERACTION train/val cases), so every target is scored;
* ``nominal_sizes``: Argoverse 2 gives no object sizes; vehicles without one get a nominal
  footprint (:data:`NOMINAL_SIZES`, length x width [m]) so that collision metrics see cars,
  not the 0.5 m default of unsized agents; pedestrians and unknown objects stay unsized.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from thomas_env.data.sizes import NOMINAL_SIZES, with_nominal_sizes
from thomas_env.datatypes import FUTURE_STEPS, HISTORY_STEPS, VULNERABLE_TYPES, Scene, Source
from thomas_env.errors import ConfigError


def sliding_windows(scene: Scene, *, history: int = HISTORY_STEPS, future: int = FUTURE_STEPS,
                    stride: int = 10, min_targets: int = 1,
                    nominal_sizes: bool = True) -> list[Scene]:
    """Cases of ``history + future`` steps cut from ``scene`` every ``stride`` steps.

    Returns:
        The windows in time order, ``history_steps = history``; source case ids
        ``<case_id>w<k>`` (k the window index), same format, file and map.

    Raises:
        ConfigError: non-positive ``history`` / ``stride``, negative ``future``.
    """
    for name, v, lo in (("history", history, 1), ("future", future, 0), ("stride", stride, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ConfigError(f"{name} must be an integer >= {lo}, got {v!r}")
    length = history + future
    tr = scene.trajectory
    ag = scene.agents
    if nominal_sizes:
        ag = with_nominal_sizes(ag)
    vulnerable = np.isin(ag.types, np.asarray(sorted(VULNERABLE_TYPES)))
    out = []
    for k, w in enumerate(range(0, scene.num_steps - length + 1, stride)):
        cur = w + history - 1
        keep = np.flatnonzero(tr.valid[:, cur])
        if keep.size == 0:
            continue
        sub = tr.take(keep).slice_time(w, w + length)
        ttp = sub.valid[:, history - 1] & sub.valid[:, -1] & ~vulnerable[keep]
        if ttp.sum() < min_targets:
            continue
        src = scene.source
        out.append(Scene(
            agents=ag.take(keep),
            trajectory=sub,
            lanes=scene.lanes,
            tracks_to_predict=ttp,
            interesting_agent=np.zeros(keep.size, dtype=bool),
            history_steps=history,
            source=Source(format=src.format, file=src.file, map_file=src.map_file,
                          scenario=src.scenario, case_id=f"{src.case_id}w{k}",
                          split=src.split),
            dt=scene.dt,
        ))
    return out


def real_check_dir() -> Path:
    """The real Argoverse 2 scenario shipped with the package (registered as ``real_check``:
    ``scenarios.real_check_dir()``; CC BY-NC-SA 4.0, non-commercial use only: see the
    ``LICENSE.md`` beside it)."""
    from thomas_env.data import registered_data_dir

    return registered_data_dir("real_check")


def real_check_scenes(history: int = HISTORY_STEPS, future: int = FUTURE_STEPS,
                      stride: int = 10) -> list[Scene]:
    """The benchmark's real-traffic check: the shipped Argoverse 2 scenario cut into sliding
    4 s windows (:func:`sliding_windows`). A warning light on real traffic, too small to tune
    on (one 11 s scenario in Austin: 8 windows)."""
    from thomas_env.data.av2 import find_av2_scenarios, read_av2_scenario

    scenes = []
    for sc in find_av2_scenarios(real_check_dir()):
        scenes += sliding_windows(read_av2_scenario(sc), history=history, future=future,
                                  stride=stride)
    return scenes


__all__ = ["NOMINAL_SIZES", "real_check_dir", "real_check_scenes", "sliding_windows"]
