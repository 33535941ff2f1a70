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


class ScenarioErrors(ScenarioError):
    """Several scenario values that are wrong at once, found in one validation: every field a
    swapped agent model no longer fits (its shape follows the agents' DOF count or number).

    Attributes:
        errors: the single :class:`ScenarioError` of each problem, in the order checked (at
            least two; one problem is raised as itself).

    ``str()`` is their messages, one line each (the CLI prints ``error: LINE`` per line);
    ``source``, ``key`` and ``problem`` are the first's, for a caller that names one problem.
    """

    def __init__(self, errors):
        self.errors = tuple(errors)
        if len(self.errors) < 2 or not all(isinstance(e, ScenarioError) for e in self.errors):
            raise ValueError("errors: expected two or more ScenarioError")
        first = self.errors[0]
        self.source, self.key, self.problem = first.source, first.key, first.problem
        FormationError.__init__(self, "\n".join(str(e) for e in self.errors))


def scenario_errors(errors) -> ScenarioError:
    """One error for a list of ``ScenarioError``: the only one itself, else :class:`ScenarioErrors`
    (a ScenarioErrors among them contributes its own errors)."""
    flat = []
    for e in errors:
        flat.extend(e.errors if isinstance(e, ScenarioErrors) else (e,))
    if not flat:
        raise ValueError("errors: expected at least one ScenarioError")
    return flat[0] if len(flat) == 1 else ScenarioErrors(flat)
