"""Errors that reach the user as one clean line."""

from __future__ import annotations


class FormationError(Exception):
    """Base class of every error formation_mj reports to the user.

    The CLI prints ``error: <str(exc)>`` and exits with :attr:`exit_code`.
    """

    exit_code = 2


class ModelError(FormationError):
    """An agent or estimate MJCF file that cannot be used.

    Attributes:
        path: the MJCF file the problem is in (or ``None`` for in-memory XML).
        reason: what is wrong, one line.
    """

    def __init__(self, path, reason: str):
        self.path = path
        self.reason = reason
        where = f"{path}: " if path is not None else ""
        super().__init__(f"{where}{reason}")


class ScenarioError(FormationError):
    """A scenario value that is wrong: names the file, the dotted key and the problem."""

    def __init__(self, source, key: str | None, problem: str):
        self.source = source
        self.key = key
        self.problem = problem
        parts = [str(source)] if source is not None else []
        if key:
            parts.append(key)
        parts.append(problem)
        super().__init__(": ".join(parts))
