"""Typed errors that say where the problem is.

Every error raised for bad input is a :class:`ThomasEnvError`. The CLI prints ``str(err)`` as one
line and exits with code 2 (no traceback unless ``--debug``).
"""

from __future__ import annotations


class ThomasEnvError(Exception):
    """Base class of every error this package raises on purpose."""


def _where(**parts: object) -> str:
    # a row given as text already names itself ("line 441", "way 12", "lane_segment 7"):
    # printed bare, not as "row line 441"
    return ", ".join(str(v) if k == "row" and isinstance(v, str) else f"{k} {v}"
                     for k, v in parts.items() if v is not None)


class DataError(ThomasEnvError, ValueError):
    """Bad input data: names the file, the row (or OSM element id) and the field.

    Args:
        message: what is wrong.
        file: path of the offending file.
        row: 1-based line number in a CSV (header is line 1), or an OSM element such as
            ``"way 12"``; ``None`` when the problem is not tied to one row.
        field: column or attribute name.
    """

    def __init__(
        self,
        message: str,
        *,
        file: object = None,
        row: object = None,
        field: str | None = None,
    ) -> None:
        self.message = message
        self.file = None if file is None else str(file)
        self.row = row
        self.field = field
        where = _where(file=self.file, row=row, field=field)
        super().__init__(f"{where}: {message}" if where else message)


class PredictorError(ThomasEnvError, RuntimeError):
    """A predictor broke its contract: names the predictor, the case/scene, the step and the field."""

    def __init__(
        self,
        message: str,
        *,
        predictor: str | None = None,
        case: object = None,
        step: object = None,
        field: str | None = None,
    ) -> None:
        self.message = message
        self.predictor = predictor
        self.case = case
        self.step = step
        self.field = field
        where = _where(predictor=predictor, case=case, step=step, field=field)
        super().__init__(f"{where}: {message}" if where else message)


class EnvError(ThomasEnvError, ValueError):
    """Bad use of an environment: names the agent, the step and the scene."""

    def __init__(
        self,
        message: str,
        *,
        agent: str | None = None,
        step: object = None,
        scene: object = None,
    ) -> None:
        self.message = message
        self.agent = agent
        self.step = step
        self.scene = scene
        where = _where(agent=agent, step=step, scene=scene)
        super().__init__(f"{where}: {message}" if where else message)


class SubmissionError(ThomasEnvError, ValueError):
    """A bad INTERPRET submission or ground-truth directory (file and row named)."""

    def __init__(self, message: str, *, file: object = None, row: object = None) -> None:
        self.message = message
        self.file = None if file is None else str(file)
        self.row = row
        where = _where(file=self.file, row=row)
        super().__init__(f"{where}: {message}" if where else message)


class CheckpointError(ThomasEnvError, ValueError):
    """A checkpoint of the wrong architecture or version (names the mismatching parameter)."""


class ConfigError(ThomasEnvError, ValueError):
    """An unknown id, option or an inconsistent configuration."""
