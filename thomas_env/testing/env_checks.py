"""``check_env``: the ecosystem's conformance tests plus a multi-step determinism check, in one
call, for an env built with your scenes, predictor and options.

::

    from thomas_env.testing import check_env
    check_env(scenes=my_scenes, predictor="my-predictor-v0", controlled="all")

Checks, in order (each failure raises :class:`~thomas_env.errors.EnvError` naming the check):

1. ``parallel_api_test``: PettingZoo's parallel API test on ``thomas_env.parallel_env(**cfg)``.
2. ``api_test``: PettingZoo's AEC API test on ``thomas_env.env(**cfg)``.
3. ``render_test``: PettingZoo's render test (``render=True``; needs matplotlib).

   Both run on the AEC env, whose cycle needs a controlled agent present at reset: with
   ``controlled="none"`` they are reported as skipped (the value says why), not run.
4. ``determinism``: two envs reset with the same seed and stepped with the same seeded random
   actions for ``steps`` steps (through episode ends and resets; steps without a live agent,
   as in log replay, count too) return identical
   observations, rewards, terminations, truncations and infos, the joint prediction and the
   online metrics included. PettingZoo's own seed test looks at one step only; a predictor
   that draws from an unseeded generator, or state that leaks between episodes, shows up here.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from thomas_env.errors import EnvError


def check_determinism(make_env: Callable[[], object], *, steps: int = 100, seed: int = 42,
                      action_seed: int = 3) -> int:
    """Two envs from ``make_env()``, same seed and actions: identical outputs for ``steps`` steps.

    Args:
        make_env: builds a fresh PettingZoo parallel env.
        steps: env steps compared (episode resets in between do not count).
        seed: the ``reset`` seed.
        action_seed: seed of the random actions (uniform over each agent's action space).

    Returns:
        The number of episode resets seen.

    Raises:
        EnvError: the first output that differs, with the step.
    """
    from gymnasium.utils.env_checker import data_equivalence

    envs = [make_env(), make_env()]

    def same(a, b, what: str, step: int) -> None:
        if not data_equivalence(a, b, exact=True):
            raise EnvError(f"determinism: {what} differ between two envs with the same seed "
                           "and actions", step=step)

    same(envs[0].reset(seed=seed), envs[1].reset(seed=seed), "reset observations/infos", 0)
    rng = np.random.default_rng(action_seed)
    done = resets = 0
    names = ("observations", "rewards", "terminations", "truncations", "infos")
    def ended(e) -> bool:
        # this package's env: its episode summary marks the end (log replay and agents that
        # enter later step on with no live agent); another env: no live agent left
        if hasattr(e, "episode_summary") and hasattr(e, "episode_over"):
            return e.episode_over or e.episode_summary is not None
        return not e.agents

    while done < steps:
        if ended(envs[0]):
            if not ended(envs[1]):
                raise EnvError("determinism: one env ended its episode, the other did not",
                               step=done)
            resets += 1
            if resets > steps + 1:
                raise EnvError("determinism: every episode ends at reset; nothing to step")
            same(envs[0].reset(), envs[1].reset(), "reset observations/infos", done)
            continue
        if list(envs[0].agents) != list(envs[1].agents):
            raise EnvError("determinism: the live agents differ", step=done)
        acts = {}
        for a in envs[0].agents:
            sp = envs[0].action_space(a)
            if hasattr(sp, "low"):
                acts[a] = rng.uniform(sp.low, sp.high).astype(sp.dtype)
            else:
                sp.seed(int(rng.integers(2**31)))
                acts[a] = sp.sample()
        out0, out1 = envs[0].step(acts), envs[1].step(dict(acts))
        for name, x, y in zip(names, out0, out1, strict=True):
            same(x, y, name, done)
        done += 1
    for e in envs:
        e.close()
    return resets


def check_env(*, num_cycles: int = 100, steps: int = 100, seed: int = 42, render: bool = True,
              **cfg) -> dict:
    """Run the checks of the module docstring on envs built with ``cfg``.

    Args:
        num_cycles: cycles of PettingZoo's API tests.
        steps: steps of the determinism check.
        seed: reset seed of the determinism check.
        render: also run PettingZoo's ``render_test``.
        **cfg: what ``thomas_env.parallel_env`` / ``thomas_env.env`` take (``scenes``,
            ``predictor`` and the env options); the default is the bundled default scenes with
            ``constant-velocity-v0``.

    Returns:
        ``{check: "passed"}`` for each check run (``"skipped: ..."`` for a skipped one), plus
        ``"resets"`` of the determinism check.

    Raises:
        EnvError: the first check that fails, named in the message (the underlying error is
            chained).
    """
    from pettingzoo.test import api_test, parallel_api_test, render_test

    import thomas_env

    def run(name: str, fn) -> None:
        try:
            fn()
        except Exception as e:
            if isinstance(e, EnvError) and str(e.message).startswith(name):
                raise
            raise EnvError(f"{name} failed: {type(e).__name__}: {e}") from e
        report[name] = "passed"

    report: dict = {}
    run("parallel_api_test",
        lambda: parallel_api_test(thomas_env.parallel_env(**cfg), num_cycles=num_cycles))
    if cfg.get("controlled") == "none":
        # PettingZoo's AEC cycle needs an agent present at reset (thomas_env.env raises)
        why = "skipped: controlled='none' has no agent for PettingZoo's AEC cycle"
        report["api_test"] = why
        if render:
            report["render_test"] = why
    else:
        run("api_test", lambda: api_test(thomas_env.env(**cfg), num_cycles=num_cycles))
        if render:
            run("render_test", lambda: render_test(
                lambda render_mode=None: thomas_env.env(render_mode=render_mode, **cfg)))
    def determinism() -> None:
        report["resets"] = check_determinism(lambda: thomas_env.parallel_env(**cfg),
                                             steps=steps, seed=seed)

    run("determinism", determinism)
    return report
