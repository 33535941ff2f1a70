"""Scenario files: TOML data, validated up front, into a :class:`Scenario`.

Scenario files are data: they are parsed with ``tomllib`` and nothing in them is evaluated.
Every check runs before any simulation or output; a failure raises
:class:`~formation_mj.errors.ScenarioError` naming the file, the dotted key path and the
problem. The same validation applies to ``--set KEY=VALUE`` overrides and to scenarios built
in code with :func:`scenario_from_dict`. The keys are documented in the README.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import difflib
import functools
import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np

from .. import controllers
from .agents import AgentInfo, inspect_agent, not_found_hint, resolve_agent_path
from .builder import INTEGRATORS
from .bundled import bundled_hint, scenario_path
from ..errors import ModelError, ScenarioError, ScenarioErrors, scenario_errors
from ..maths.obstacles import DEFAULT_RGBA, SIZE_LEN, SIZE_MEANING, Obstacle
from ..maths.obstacles import TYPES as OBSTACLE_TYPES
from ..maths.references import Formation, Polynomial, Reference, Sinusoids, Transition
from .robots import ACTUATOR_MODES, AS_PUBLISHED, BASE_MODES, Adaptation
from ..values import flatten as _flatten, numeric_array as _numeric_array

NAME_RE = re.compile(r"[A-Za-z0-9_.-]+")  # use fullmatch (see formation_mj.outputs.check_name)

# key -> allowed subkeys (None: a leaf); the schema for unknown-key detection.
SCHEMA = {
    "name": None, "description": None, "duration": None, "seed": None,
    "sim": {"timestep", "integrator", "control", "control_period", "gravity", "contacts", "floor", "fluid_density",
            "fluid_viscosity", "memory"},
    "agents": {"model", "count", "masses", "initial_positions", "initial_velocities", "force_limits",
               "base_positions", "actuators", "lock_joints", "base"},
    "average": {"kind", "coefficients", "offset", "amplitude", "omega", "phase"},
    "formation": {"initial", "transitions"},
    "controller": None,  # checked per controller kind
    "decomposition": {"kind"},
    "estimate": {"masses", "model", "disturbance"},
    "sensing": None,  # checked by formation_mj.maths.sensing
    "identify": None,  # the excitation experiment of `formation-mj identify`, checked by formation_mj.commands.identify
    "disturbances": None,  # an array of tables ([[disturbances]]), checked by formation_mj.maths.disturbances
    "output": {"video", "video_frame", "fps", "width", "height", "rerun", "log_every"},
    "metrics": {"threshold", "after"},
    "compare": None,  # [compare.NAME] controller variants, checked by formation_mj.commands.compare
    "obstacles": None,  # an array of tables ([[obstacles]]), checked by _obstacles
}
TRANSITION_KEYS = {"start", "end", "to"}
OBSTACLE_KEYS = {"type", "pos", "size", "rgba"}


@dataclasses.dataclass(frozen=True)
class SimConfig:
    timestep: float
    integrator: str
    control: str
    control_period: float
    gravity: tuple
    contacts: bool
    floor: bool = False
    fluid_density: float = 0.0  # kg/m^3: MuJoCo's fluid forces (inertia-box model), 0 = off
    fluid_viscosity: float = 0.0  # Pa s
    memory: int | None = None  # bytes of MuJoCo's arena (MJCF <size memory>); None: sized by the builder


@dataclasses.dataclass(frozen=True)
class AgentsConfig:
    model: Path
    info: AgentInfo
    count: int
    masses: np.ndarray | None
    initial_positions: np.ndarray
    initial_velocities: np.ndarray
    force_limits: np.ndarray | None = None  # (n, m) N (N m): |T| limit per DOF, as actuator ctrlrange
    base_positions: np.ndarray | None = None  # (n, 3) m: where each agent's file is placed
    adaptation: Adaptation = AS_PUBLISHED  # how the file is adapted when it is parsed (formation_mj.model.robots)


@dataclasses.dataclass(frozen=True)
class EstimateConfig:
    """What the controller believes: other masses and/or another agent file (None: exact)."""

    masses: np.ndarray | None = None
    model: Path | None = None
    disturbance: float = 0.0  # F^ = disturbance * F ("unknown" 0, "known" 1)
    #: what MuJoCo's compiler warned of in the ``model`` file (AgentInfo.compile_notes), printed as notes
    compile_notes: tuple[str, ...] = ()

    @property
    def exact(self) -> bool:
        return self.masses is None and self.model is None


@dataclasses.dataclass(frozen=True)
class OutputConfig:
    video: bool = False
    video_frame: str = "world"  # "world": a camera following the group; "group": fixed in the group's frame
    fps: int = 30
    width: int = 640
    height: int = 480
    rerun: bool = True
    log_every: int = 1


@dataclasses.dataclass(frozen=True)
class MetricsConfig:
    threshold: float = 1e-3
    after: float | None = None


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build it with :func:`load_scenario` or :func:`scenario_from_dict`."""

    name: str
    description: str
    duration: float
    seed: int
    sim: SimConfig
    agents: AgentsConfig
    reference: Reference
    controller: str
    controller_params: object
    estimate: EstimateConfig
    output: OutputConfig
    metrics: MetricsConfig
    source: Path | None
    resolved: dict
    obstacles: tuple = ()  # formation_mj.maths.obstacles.Obstacle
    disturbances: object = None  # formation_mj.maths.disturbances.Disturbances
    sensing: object = None  # formation_mj.maths.sensing.SensingConfig
    decomposition: str = "holonomic"  # "holonomic" or "integrated" (configuration-dependent agents)
    overrides: tuple = ()  # the ``KEY=VALUE`` overrides load_scenario applied to the file, in order

    @property
    def n(self) -> int:
        return self.agents.count

    @property
    def m(self) -> int:
        return self.agents.info.dof


# ----------------------------------------------------------------------------- loading
def load_scenario(path, overrides=None) -> Scenario:
    """Reads and validates a TOML scenario file.

    Args:
        path: the file; a str is looked up as a SCENARIO argument is (a bare name: ``NAME``,
            ``NAME.toml`` in the current folder, else the bundled scenario), a ``pathlib.Path``
            is taken as it is (the command line passes the file its lookup found: ``./NAME``
            given there stays that file); a missing one named as a bundled scenario says to
            give the name as a str.
        overrides: optional ``KEY=VALUE`` strings (dotted key paths, TOML values) applied
            before validation, as ``formation-mj run --set`` does.

    Raises:
        ScenarioError: with file, key path and problem.
        TypeError: ``path`` is no str or path, or ``overrides`` is no list of strings (a single
            str is refused, not split into characters: ``overrides=["duration=2"]``).
    """
    _check_path(path)
    path = scenario_path(path) if isinstance(path, str) else Path(path)  # ("seed_ch6_ct": bundled)
    overrides = _check_overrides(overrides)
    original = read_scenario_toml(path)
    data = apply_overrides(original, overrides, source=path)
    try:
        return dataclasses.replace(scenario_from_dict(data, source=path, base_dir=path.parent),
                                   overrides=tuple(overrides))
    except ScenarioError as exc:
        said = attributed(exc, overrides, original)
        if said is exc:
            raise
        raise said from None


def attributed(exc: ScenarioError, overrides, original: dict) -> ScenarioError:
    """A validation error of a document made from ``original`` (the file's) and ``overrides``
    (``KEY=VALUE``), as ``run`` says it: ``--set KEY=VALUE: KEY: problem`` when an override set
    the key (:func:`override_of`), else naming the overrides given; ``exc`` itself when it is
    of a subclass (a missing agent file, ...); each of several (:class:`ScenarioErrors`) so.
    Every command that takes ``--set`` says it so."""
    if isinstance(exc, ScenarioErrors):
        return ScenarioErrors([attributed(e, overrides, original) for e in exc.errors])
    if isinstance(exc, StepsError):  # duration / sim.timestep: named after the key an override set
        setter = {k: override_of(k, overrides, original) for k in exc.keys}
        key = next((k for k in exc.keys if setter[k] is not None), None)
        if key is None:
            return _with_overrides(exc, overrides)
        return ScenarioError(exc.source, f"--set {setter[key]}: {key}", exc.problems[key])
    if type(exc) is not ScenarioError:
        return exc
    item = override_of(exc.key, overrides, original)
    if item is None:
        hint = _kind_change_hint(exc, overrides, original)
        return _with_overrides(ScenarioError(exc.source, exc.key, exc.problem + hint) if hint else exc, overrides)
    return ScenarioError(exc.source, f"--set {item}: {exc.key}", exc.problem)


def _kind_change_hint(exc: ScenarioError, overrides, original: dict) -> str:
    """For "controller.KEY: unknown key" where an override changed ``controller.kind`` and KEY
    is the file's (a gain of the old law, kept because ``--set`` merges into the table): how to
    replace the whole table, with the override's kind and its other ``controller.*`` values."""
    key = exc.key or ""
    old = original.get("controller") if isinstance(original, dict) else None
    leaf = key[len("controller."):]
    if not (key.startswith("controller.") and exc.problem.startswith("unknown key") and isinstance(old, dict)
            and leaf in old):
        return ""
    values: dict[str, str] = {}
    for item in overrides:
        name, _, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if name.startswith("controller.") and "." not in name[len("controller."):]:
            values[name[len("controller."):]] = text
    kind = values.get("kind")
    if kind is None:
        return ""
    kind_value = parse_override_value(kind, exc.source, "controller.kind")
    if kind_value == old.get("kind"):
        return ""
    parts = [f"kind={json.dumps(str(kind_value))}"]
    for k, text in values.items():
        if k != "kind":
            parts.append(f"{k}={text if _is_toml_value(text) else json.dumps(text)}")
    return (f" (controller.kind was changed from {old.get('kind')!r} by --set and {leaf} is the file's, of its law; "
            f"replace the whole table: --set 'controller={{{', '.join(parts)}}}')")


def _is_toml_value(text: str) -> bool:
    try:
        tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return False
    return True


def _check_path(path) -> None:
    """``load_scenario``'s ``path``: a str or an os.PathLike (a dict is scenario_from_dict's)."""
    import os

    if isinstance(path, dict):
        raise TypeError("path: expected a scenario file (a str or a Path), got a dict; "
                        "formation_mj.scenario_from_dict(data) validates a scenario given as a dict")
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path: expected a scenario file (a str or a Path), got {type(path).__name__}")


def _check_overrides(overrides) -> list[str]:
    """``load_scenario``'s ``overrides`` as a list: None, or an iterable of ``KEY=VALUE`` strings.
    One str is a TypeError (iterating it would give its characters as overrides)."""
    if overrides is None:
        return []
    if isinstance(overrides, str):
        raise TypeError(f"overrides: expected a list of \"KEY=VALUE\" strings, got a str {_short(overrides)}; "
                        f"give a list: overrides=[{_short(overrides)}]")
    try:
        items = list(overrides)
    except TypeError:
        raise TypeError(f"overrides: expected a list of \"KEY=VALUE\" strings, got {type(overrides).__name__}") \
            from None
    for i, x in enumerate(items):
        if not isinstance(x, str):
            raise TypeError(f"overrides[{i}]: expected a \"KEY=VALUE\" string, got {type(x).__name__} {_short(x)}")
    return items


def _with_overrides(exc: ScenarioError, overrides) -> ScenarioError:
    """``exc`` (at a key no override set) saying which overrides were given: one of them may be
    the cause (``--set agents.count=7`` makes the file's six masses the wrong shape)."""
    if not overrides or exc.source is None:
        return exc
    given = " ".join(f"--set {item}" for item in overrides)
    return ScenarioError(f"{exc.source} (with {given})", exc.key, exc.problem)


def override_of(key: str | None, overrides, original: dict) -> str | None:
    """The last ``KEY=VALUE`` override an error at ``key`` (a dotted path, ``[i]`` indices
    allowed) comes from: one that set ``key`` or a table holding it, or one that made ``key``
    itself (a table the file does not have, e.g. a misspelt one), or an element of the list at
    ``key``; or None."""
    if not key:
        return None
    found = None
    for item in overrides:
        name = item.split("=", 1)[0].strip()
        inside = key == name or (len(key) > len(name) and key.startswith(name) and key[len(name)] in ".[")
        below = len(name) > len(key) and name.startswith(key) and name[len(key)] in ".["
        # (a list whose element it set, or a table it made: a misspelt one the file does not have)
        if inside or (below and (name[len(key)] == "[" or not _has(original, key))):
            found = item
    return found


def _has(data, key: str) -> bool:
    """True when the dotted path ``key`` (``[i]`` indices allowed) is in ``data``."""
    for seg in key.split("."):
        mt = _SEGMENT.match(seg)
        if not mt or not isinstance(data, dict) or mt.group(1) not in data:
            return False
        data = data[mt.group(1)]
        for i in (int(x) for x in re.findall(r"\[(\d+)\]", mt.group(2))):
            if not isinstance(data, list) or i >= len(data):
                return False
            data = data[i]
    return True


def read_scenario_toml(path: Path) -> dict:
    """:func:`read_toml` of a file given as a scenario: a sweep spec is :class:`SweepSpecGiven`
    (one line saying so and naming the command that takes it, before any override or key check)."""
    data = read_toml(Path(path))
    if looks_like_sweep_spec(data):
        raise SweepSpecGiven(path, None, f"this is a sweep spec, not a scenario (run it with "
                                         f"`formation-mj sweep {path}`)")
    return data


class SweepSpecGiven(ScenarioError):
    """A sweep spec was given where a scenario is expected (``validate`` then checks it as one)."""


def looks_like_sweep_spec(data: dict) -> bool:
    """A sweep spec names its scenario as ``base`` (no scenario has that key) and has no [agents]."""
    return isinstance(data, dict) and "base" in data and "agents" not in data


def looks_like_scenario(data: dict) -> bool:
    """A scenario has [agents] or a duration and no ``base`` (what a sweep spec must have)."""
    return isinstance(data, dict) and "base" not in data and ("agents" in data or "duration" in data)


def read_toml(path: Path) -> dict:
    """Parses a TOML file; syntax errors carry the line and column."""
    if not path.exists():
        raise ScenarioError(path, None, f"file not found{bundled_hint(path)}")
    from ..inputs import NotRegular, read_regular

    try:
        raw = read_regular(path)
    except NotRegular as exc:
        raise ScenarioError(path, None, str(exc)) from None
    try:
        text = raw.decode("utf-8")
        return tomllib.loads(text)
    except UnicodeDecodeError:
        raise ScenarioError(path, None, "not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(path, None, _xml_given(path, text) or f"TOML syntax error: {exc}") from None


def _xml_given(path: Path, text: str) -> str | None:
    """What to say of an XML file given for TOML (an agent's MJCF, most likely; a TOML document
    cannot start with '<'), or None."""
    from .agents import xml_root

    root = xml_root(text)
    if root is None:
        return None
    if root != "mujoco":
        return f"an XML file (its root element is <{root}>), not TOML"
    return (f"an MJCF agent file (XML), not TOML: `formation-mj info {path}` describes the agent; "
            f"a scenario uses it as agents.model")


_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


def apply_overrides(data: dict, overrides, *, source=None) -> dict:
    """Applies ``KEY=VALUE`` overrides (a deep copy of ``data`` is returned)."""
    data = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(source, f"--set {item}", "expected KEY=VALUE")
        key, text = item.split("=", 1)
        key = key.strip()
        value = parse_override_value(text.strip(), source, key)
        segments = key.split(".")
        target = data
        for pos, seg in enumerate(segments):
            mt = _SEGMENT.match(seg)
            if not mt:
                raise ScenarioError(source, f"--set {key}", f"bad key path segment {seg!r}")
            name, idx = mt.group(1), [int(i) for i in re.findall(r"\[(\d+)\]", mt.group(2))]
            last = pos == len(segments) - 1
            if not isinstance(target, dict):
                raise ScenarioError(source, f"--set {key}", f"{'.'.join(segments[:pos])} is not a table")
            if last and not idx:
                target[name] = value
                break
            if name not in target:
                if idx:
                    raise ScenarioError(source, f"--set {key}", f"{name} does not exist, cannot index it")
                target[name] = {}
            target = target[name]
            for j, i in enumerate(idx):
                if not isinstance(target, list) or i >= len(target):
                    raise ScenarioError(source, f"--set {key}", f"index [{i}] is out of range")
                if last and j == len(idx) - 1:
                    target[i] = value
                else:
                    target = target[i]
    return data


_BARE_PATH = re.compile(r"(\.{1,2}|~)?/[A-Za-z0-9_.\-/+]*|[A-Za-z0-9_.\-+]+/[A-Za-z0-9_.\-/+]*")


def parse_override_value(text: str, source, key: str):
    """A TOML value; a bare word (e.g. ``sliding_mode``) or a bare path (``../robots/arm.xml``,
    ``/abs/arm.xml``, ``~/arm.xml``) is taken as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.\-/]*", text) or _BARE_PATH.fullmatch(text):
            return text
        raise ScenarioError(source, f"--set {key}", f"value {text!r} is not a TOML value") from None


# ----------------------------------------------------------------------------- checks
class Checker:
    """Typed, path-aware reads from a scenario table; every failure names the key path.

    ``misfits``: a list shared with the checker's :meth:`sub` checkers, or None. With a list, a
    value whose shape follows the agents (their DOF count or number: ``by_agents=True``, every
    :meth:`gain`) and does not fit them is appended to it as a ScenarioError (:meth:`misfit`)
    and validation goes on with a stand-in of the wanted shape, so that one run names every
    field a swapped agent model no longer fits (:func:`scenario_from_dict` raises them all);
    without, it is raised as every other failure is."""

    def __init__(self, source, prefix: str = "", *, misfits: list | None = None):
        self.source = source
        self.prefix = prefix
        self.misfits = misfits

    def sub(self, name: str) -> "Checker":
        return Checker(self.source, self.key(name), misfits=self.misfits)

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def fail(self, name, problem: str):
        raise ScenarioError(self.source, self.key(name) if name is not None else (self.prefix or None), problem)

    def misfit(self, name: str, problem: str, stand_in):
        """A value at ``name`` that does not fit the agents: collected with ``stand_in`` (a value
        the checks after it can use) returned when this checker collects misfits, else raised."""
        if self.misfits is None:
            self.fail(name, problem)
        self.misfits.append(ScenarioError(self.source, self.key(name), problem))
        return stand_in

    def misfitted(self, name: str | None = None) -> bool:
        """Whether a misfit was collected at ``name`` (None: anywhere under this checker's prefix)."""
        key = self.key(name) if name is not None else self.prefix
        return any(e.key == key or e.key.startswith(key + ".") or e.key.startswith(key + "[")
                   for e in self.misfits or ())

    def unknown(self, table: dict, allowed) -> None:
        for k in table:
            if k not in allowed:
                close = difflib.get_close_matches(k, sorted(allowed), n=1, cutoff=0.6)
                hint = f"; did you mean '{close[0]}'?" if close else f"; known keys: {', '.join(sorted(allowed))}"
                self.fail(k, f"unknown key{hint}")

    def table(self, data: dict, name: str, required: bool = False) -> dict:
        if name not in data:
            if required:
                self.fail(name, "missing table")
            return {}
        value = data[name]
        if not isinstance(value, dict):
            self.fail(name, f"expected a table, got {_typename(value)}")
        return value

    def number(self, table, name, *, default=None, required=False, positive=False, nonneg=False):
        if name not in table:
            if required or default is None and required:
                self.fail(name, "missing")
            return default
        v = table[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(name, f"expected a number, got {_given_for_number(v)}")
        try:
            f = float(v)
        except OverflowError:  # an integer beyond the float range
            self.fail(name, f"{_short(v)} is too large")
        if not math.isfinite(f):
            self.fail(name, f"{v} is not finite")
        if positive and not f > 0:
            self.fail(name, f"{_exact(v)} must be positive")
        if nonneg and not f >= 0:
            self.fail(name, f"{_exact(v)} must not be negative")
        return f

    def positive(self, table, name, *, default=None, required=False):
        return self.number(table, name, default=default, required=required, positive=True)

    def integer(self, table, name, *, default=None, required=False, minimum=None, maximum=None):
        if name not in table:
            if required:
                self.fail(name, "missing")
            return default
        v = table[name]
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(name, f"expected an integer, got {_given(v)}")
        if minimum is not None and v < minimum:
            self.fail(name, f"{v} must be at least {minimum}")
        if maximum is not None and v > maximum:
            self.fail(name, f"{v} must be at most {maximum}")
        return v

    def boolean(self, table, name, *, default):
        if name not in table:
            return default
        v = table[name]
        if not isinstance(v, bool):
            self.fail(name, f"expected true or false, got {_typename(v)}")
        return v

    def string(self, table, name, *, default=None, required=False):
        if name not in table:
            if required:
                self.fail(name, "missing")
            return default
        v = table[name]
        if not isinstance(v, str):
            self.fail(name, f"expected a string, got {_typename(v)}")
        return v

    def choice(self, table, name, choices, *, default=None, required=False):
        v = self.string(table, name, default=default, required=required)
        if v is not None and v not in choices:
            folded = [c for c in choices if c.lower() == v.lower()]
            close = folded or difflib.get_close_matches(v, list(choices), n=1, cutoff=0.5)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            self.fail(name, f"{v!r} is not one of {', '.join(choices)}{hint}")
        return v

    def array(self, table, name, shape, *, required=False, default=None, what=None,
              positive=False, nonneg=False, by_agents=False) -> np.ndarray | None:
        """A numeric array of exactly ``shape`` (None entries in shape match any length).
        ``by_agents``: the shape follows the agents' DOF count or number (a misfit is
        collected, see :meth:`misfit`)."""
        if name not in table:
            if required:
                self.fail(name, "missing")
            return default
        return self.array_value(table[name], name, shape, what=what, positive=positive, nonneg=nonneg,
                                by_agents=by_agents)

    def array_value(self, v, name, shape, *, what=None, positive=False, nonneg=False, by_agents=False):
        arr = _numeric_array(v)
        lengths = _ragged_rows(v)
        if arr is None and lengths is not None:
            self.fail(name, f"rows have unequal lengths ({', '.join(map(str, lengths))}): every row needs "
                            "the same number of entries")
        if arr is None:
            bad = _first_non_number(v)
            self.fail(name, f"expected {'a list of numbers' if len(shape) == 1 else 'a list of lists of numbers'}"
                            f", got {_short(v)}{f' ({bad})' if bad else ''}")
        if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
            want = " x ".join("any" if s is None else str(s) for s in shape)
            got = " x ".join(str(s) for s in arr.shape) if arr.ndim else "a scalar"
            problem = f"expected shape {want}{f' ({what})' if what else ''}, got {got}"
            if by_agents:
                return self.misfit(name, problem, _stand_in(arr, shape, positive=positive))
            self.fail(name, problem)
        if not np.all(np.isfinite(arr)):
            at = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0]) if arr.ndim else ()
            where = "".join(f"[{i}]" for i in at)
            self.fail(name, f"all values must be finite{f', got {_fmt(arr[at])} at {where}' if where else ''}")
        if positive and np.any(arr <= 0):
            self.fail(name, f"all values must be positive, got {_fmt(arr[arr <= 0][0])}")
        if nonneg and np.any(arr < 0):
            self.fail(name, f"values must not be negative, got {_fmt(arr[arr < 0][0])}")
        return arr

    def gain(self, table, name, n, m, *, default=None, required=False, allow_zero=False):
        """A gain: a number, a per-DOF list (m) or, when n > 1, a full (n, m) list."""
        if name not in table:
            if required:
                self.fail(name, "missing")
            return default
        v = table[name]
        arr = _numeric_array(v)
        if arr is None or not (arr.ndim == 0 or arr.shape == (m,) or (n > 1 and arr.shape == (n, m))):
            full = f" or {n} x {m} (one row per decomposed coordinate)" if n > 1 else ""
            problem = f"expected a number, a list of {m} (one per DOF){full}, got {_short(v)}"
            if arr is None:
                self.fail(name, problem)
            return self.misfit(name, problem, np.asarray(1.0))  # (numbers, of a shape the agents do not have)
        if not np.all(np.isfinite(arr)):
            self.fail(name, "all values must be finite")
        bad = arr < 0 if allow_zero else arr <= 0
        if np.any(bad):
            rule = "must not be negative" if allow_zero else "must be positive for the law to be stable"
            self.fail(name, f"{_fmt(np.atleast_1d(arr)[np.atleast_1d(bad)][0])} {rule}")
        return arr


def _stand_in(arr: np.ndarray, shape, *, positive: bool) -> np.ndarray:
    """An array of ``shape`` for a misfit ``arr`` (a None entry: ``arr``'s length there when it
    has as many axes, else 1): ones when the values must be positive, else zeros."""
    dims = tuple(s if s is not None else (arr.shape[i] if arr.ndim == len(shape) else 1)
                 for i, s in enumerate(shape))
    return np.ones(dims) if positive else np.zeros(dims)


def _ragged_rows(v):
    """The row lengths of a list of lists of numbers whose rows differ in length, else None."""
    if not isinstance(v, list) or not v or not all(isinstance(r, list) for r in v):
        return None
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for r in v for x in r):
        return None
    lengths = [len(r) for r in v]
    return lengths if len(set(lengths)) > 1 else None


def _typename(v) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a table"}.get(type(v), type(v).__name__)


def _given(v) -> str:
    """What was given instead of an integer, for a one-line error: a number as written (``4.5``;
    ``4.0`` with how to write it), a string or boolean as written and what it is; a list or a
    table by its kind."""
    if isinstance(v, bool):
        return f"{str(v).lower()} (a boolean)"
    if isinstance(v, float):
        return f"{v!r} (write {int(v)}, without the decimal point)" if v.is_integer() else f"{v!r}"
    if isinstance(v, str):
        return f"{_short(v)} (a string)"
    return _typename(v)


def _check_total_mass(check: Checker, name: str, masses: np.ndarray | None) -> None:
    """``masses`` (n,) must sum within the float range: the decomposition divides by
    M_s = sum M_i (3.3), and an infinite M_s is no group of agents (numpy would only warn of an
    overflow in the middle of the run). Python's float sum: inf, and no warning, when it overflows."""
    if masses is not None and not math.isfinite(sum(float(x) for x in masses)):
        check.fail(name, f"the masses sum beyond the largest float ({_fmt(np.finfo(float).max)}): "
                         "they are not the masses of any agents")


def _check_body_scale(check: Checker, name: str, masses: np.ndarray | None, info: AgentInfo) -> None:
    """``masses`` (n,) scale each agent's body masses and diagonal inertias by
    ``masses[i] / info.total_mass`` (builder._scale_masses); MuJoCo refuses to compile a moving
    body whose mass or inertia falls below ``mujoco.mjMINVAL`` (1e-15), an error that named the
    asset and not this field. The file's zero masses and inertias stay zero and are not checked."""
    model = info.model
    if masses is None or model is None or check.misfitted(name):
        return
    import mujoco

    own = np.concatenate([model.body_mass[1:], model.body_inertia[1:].ravel()])
    own = own[own > 0]
    if own.size == 0:
        return
    for i, mass in enumerate(masses):
        factor = float(mass) / info.total_mass
        if (own * factor).min() < mujoco.mjMINVAL:
            least = mujoco.mjMINVAL / own.min() * info.total_mass
            check.fail(name, f"agent {i}'s {_fmt(float(mass))} kg scales the bodies of {info.path.name} to a mass or "
                             f"inertia below MuJoCo's smallest ({_fmt(mujoco.mjMINVAL)}), which does not compile: "
                             f"give at least about {least:.3g} kg")


def _given_for_number(v) -> str:
    """What was given instead of a number, for a one-line error: a string, boolean, list or date
    as written and what it is (``'fifty' (a string)``, ``true (a boolean)``); a table by its kind."""
    if isinstance(v, bool):
        return f"{str(v).lower()} (a boolean)"
    if isinstance(v, str):
        return f"{_short(v)} (a string)"
    if isinstance(v, list):
        return f"{_short(v)} (a list)"
    if isinstance(v, (datetime.date, datetime.time)):  # (datetime is a date)
        kind = "a date and time" if isinstance(v, datetime.datetime) else f"a {type(v).__name__}"
        return f"{v.isoformat()} ({kind})"
    return _typename(v)


def _exact(v) -> str:
    """A number as the user wrote it, as short as it goes: ``-1`` for -1.0, but ``-1.0000001``
    in full (``_fmt``'s six significant digits would print the limit it broke, not the value)."""
    if isinstance(v, int):
        return str(v)
    short = f"{v:g}"
    return short if float(short) == v else repr(v)


def _first_non_number(v, at: str = "") -> str | None:
    """Where in a nested list ``v`` its first entry that is no number is, and what it is
    (``"[1][0] is a boolean"``); None when every leaf is a number."""
    if not isinstance(v, list):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            kind = {bool: "a boolean", str: "a string", dict: "a table"}.get(type(v), type(v).__name__)
            return f"{at} is {kind}" if at else None
        return None
    for i, x in enumerate(v):
        found = _first_non_number(x, f"{at}[{i}]")
        if found:
            return found
    return None


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _fmt(v) -> str:
    return f"{float(v):g}"


# ----------------------------------------------------------------------------- building
# ----------------------------------------------------------------------------- [compare.NAME] variants
# The variant tables of `formation-mj compare` (formation_mj.commands.compare) are part of the scenario document:
# the loader validates each as a full scenario, so their reader lives here, below the command.
VARIANT_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")
#: Scenario tables a [compare.NAME] table may replace.
REPLACEABLE = ("sim", "agents", "average", "formation", "controller", "estimate", "output", "metrics", "sensing")
VARIANT_KEYS = ("label", "set") + REPLACEABLE


def variant_tables(data: dict, source) -> dict:
    """The ``[compare.NAME]`` tables of a scenario document, structurally checked."""
    raw = data.get("compare", {})
    if not isinstance(raw, dict) or not all(isinstance(v, dict) for v in raw.values()):
        raise ScenarioError(source, "compare", "expected tables [compare.NAME] (one per variant)")
    for name, table in raw.items():
        if not VARIANT_RE.match(name):
            raise ScenarioError(source, f"compare.{name}",
                                "a variant name starts with a letter and uses only letters, digits, '_' and '-'")
        for key in table:
            if key not in VARIANT_KEYS:
                close = difflib.get_close_matches(key, VARIANT_KEYS, n=1, cutoff=0.6)
                hint = f"; did you mean '{close[0]}'?" if close else f"; known keys: {', '.join(VARIANT_KEYS)}"
                raise ScenarioError(source, f"compare.{name}.{key}", f"unknown key{hint}")
        if "label" in table and not isinstance(table["label"], str):
            raise ScenarioError(source, f"compare.{name}.label", "expected a string")
        sets = table.get("set", [])
        if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
            raise ScenarioError(source, f"compare.{name}.set", 'expected a list of "KEY=VALUE" strings')
        for key in REPLACEABLE:
            if key in table and not isinstance(table[key], dict):
                raise ScenarioError(source, f"compare.{name}.{key}", "expected a table (it replaces the base's)")
    return raw


def _variant_data(base: dict, table: dict, source, where: str, overrides=()) -> dict:
    data = copy.deepcopy(base)
    data.pop("compare", None)
    for key in REPLACEABLE:
        if key in table:
            data[key] = copy.deepcopy(table[key])
    data = apply_overrides(data, list(table.get("set", [])), source=f"{source}: {where}")
    return apply_overrides(data, list(overrides), source=source)


def build_variant(base: dict, table: dict, *, source, base_dir, where: str, overrides=()):
    try:
        data = _variant_data(base, table, source, where, overrides)
        return scenario_from_dict(data, source=source, base_dir=base_dir)
    except ScenarioError as exc:
        raise _in_variant(exc, source, where) from None


def _in_variant(exc: ScenarioError, source, where: str) -> ScenarioError:
    """A variant's error named as ``SOURCE: compare.NAME: KEY: problem`` (each of several so)."""
    if isinstance(exc, ScenarioErrors):
        return ScenarioErrors([_in_variant(e, source, where) for e in exc.errors])
    if str(exc.source).endswith(where):  # from the variant's own set list: already named
        return exc
    return ScenarioError(source, where, f"{exc.key + ': ' if exc.key else ''}{exc.problem}")


def check_variants(data: dict, *, source, base_dir) -> None:
    """Validates every ``[compare.NAME]`` table as a full scenario (called by the scenario loader;
    ``formation-mj compare`` builds the variants with :func:`build_variant`)."""
    base = {k: v for k, v in data.items() if k != "compare"}
    scenario_from_dict(base, source=source, base_dir=base_dir)  # base errors first, under their own keys
    for name, table in variant_tables(data, source).items():
        build_variant(base, table, source=source, base_dir=base_dir, where=f"compare.{name}")


def scenario_from_dict(data: dict, *, source=None, base_dir=None) -> Scenario:
    """Validates a scenario given as plain data (the TOML document as a dict).

    Relative model paths resolve against ``base_dir`` (default: the current directory).

    Raises:
        ScenarioError: the first problem found; or :class:`~formation_mj.errors.ScenarioErrors`
            when values sized by the agents (DOF count, number) do not fit them (a swapped
            ``agents.model``): every such field, then the first other problem found after
            them, if any (one line each). Problems that leave the later checks meaningless (an
            unusable model file, a missing key) end validation at once.
    """
    misfits = []
    try:
        scenario = _validated(data, source=source, base_dir=base_dir, misfits=misfits)
    except ScenarioError as exc:
        if not misfits:
            raise
        raise scenario_errors([*misfits, exc]) from None
    if misfits:
        raise scenario_errors(misfits)
    return scenario


def _validated(data, *, source, base_dir, misfits: list) -> Scenario:
    """:func:`scenario_from_dict`'s checks, the agent-sized misfits appended to ``misfits``."""
    if not isinstance(data, dict):
        raise ScenarioError(source, None, "a scenario must be a table")
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    c = Checker(source, misfits=misfits)
    c.unknown(data, SCHEMA)
    for section, keys in SCHEMA.items():
        if keys is not None and section in data:
            c.sub(section).unknown(c.table(data, section), keys)
    if "compare" in data:  # variants for `formation-mj compare`: each must be a valid scenario
        check_variants(data, source=source, base_dir=base_dir)

    name = c.string(data, "name", required=True)
    from ..outputs import check_name

    check_name(name, source=source, key="name")
    description = c.string(data, "description", default="")
    duration = c.positive(data, "duration", required=True)
    seed = c.integer(data, "seed", default=0, minimum=0, maximum=2**63 - 1)

    # [sim]
    st = c.table(data, "sim")
    cs = c.sub("sim")
    timestep = cs.positive(st, "timestep", default=0.01)
    integrator = cs.choice(st, "integrator", tuple(INTEGRATORS), default="RK4")
    control = cs.choice(st, "control", ("continuous", "sampled"), default="continuous")
    if timestep > duration:
        cs.fail("timestep", f"{_fmt(timestep)} s is longer than the run ({_fmt(duration)} s)")
    control_period = cs.positive(st, "control_period", default=timestep)
    if control_period > duration:
        cs.fail("control_period", f"{_fmt(control_period)} s is longer than the run ({_fmt(duration)} s)")
    ratio = control_period / timestep
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        cs.fail("control_period", f"{_fmt(control_period)} is not a whole multiple of sim.timestep ({_fmt(timestep)})")
    if control == "continuous" and "control_period" in st and round(ratio) != 1:
        cs.fail("control_period", "only applies to sim.control = \"sampled\"")
    gravity = cs.array(st, "gravity", (3,), default=np.array([0.0, 0.0, -9.81]))
    contacts = cs.boolean(st, "contacts", default=False)
    floor = cs.boolean(st, "floor", default=False)
    if floor and not contacts:
        cs.fail("floor", "a colliding floor needs sim.contacts = true")
    fluid_density = cs.number(st, "fluid_density", default=0.0, nonneg=True)
    fluid_viscosity = cs.number(st, "fluid_viscosity", default=0.0, nonneg=True)
    memory = _memory(cs, st)
    steps = duration / timestep
    if steps > 5e7:
        c.fail("duration", f"{_fmt(duration)} s at sim.timestep {_fmt(timestep)} is {steps:.3g} steps (more than 5e7)")
    if steps < 1:
        c.fail("duration", f"{_fmt(duration)} s is shorter than one timestep ({_fmt(timestep)} s)")
    _check_whole_steps(c, duration, timestep)

    # [agents]
    at = c.table(data, "agents", required=True)
    ca = c.sub("agents")
    model_name = ca.string(at, "model", required=True)
    model_path = resolve_agent_path(model_name, base_dir)
    # Under-actuated agents only for controllers that declare they handle them.
    raw_kind = data.get("controller", {}).get("kind") if isinstance(data.get("controller"), dict) else None
    if not isinstance(raw_kind, str):
        raw_kind = None  # reported later as the controller.kind problem
    underactuated = bool(getattr(controllers.REGISTRY.get(raw_kind), "UNDERACTUATED", False))
    adaptation = _adaptation(at, ca)
    try:
        info = inspect_agent(model_path, underactuated=underactuated, adaptation=adaptation)
    except ModelError as exc:
        if not underactuated and "not fully actuated" in str(exc) and raw_kind in controllers.REGISTRY:
            try:
                inspect_agent(model_path, underactuated=True, adaptation=adaptation)
            except ModelError:
                pass
            else:
                ca.fail("model", f"{exc}; controller '{raw_kind}' does not handle under-actuated agents")
        if not model_path.exists():
            ca.fail("model", f"{exc}{not_found_hint(model_name, base_dir)}")
        ca.fail("model", str(exc))
    n = ca.integer(at, "count", required=True, minimum=1, maximum=100000)
    m = info.dof
    if n < 2:
        ca.fail("count", "a formation needs at least 2 agents")
    masses = ca.array(at, "masses", (n,), what="one per agent", positive=True, by_agents=True)
    _check_total_mass(ca, "masses", masses)
    _check_body_scale(ca, "masses", masses, info)
    if masses is not None and np.all(masses == info.total_mass):
        masses = None  # (the file's own: nothing to scale; the run's JSON writes unset masses so)
    q0 = ca.array(at, "initial_positions", (n, m), required=True, what=f"count rows x {m} DOFs of {model_path.name}",
                  by_agents=True)
    if not ca.misfitted("initial_positions"):  # (not of a stand-in)
        _check_in_ranges(ca, q0, info)
    v0 = ca.array(at, "initial_velocities", (n, m), default=np.zeros((n, m)),
                  what=f"count rows x {m} DOFs of {model_path.name}", by_agents=True)
    base_positions = ca.array(at, "base_positions", (n, 3), what="one world x, y, z per agent", by_agents=True)
    force_limits = _force_limits(at, ca, n, m)

    # [average]
    avt = c.table(data, "average", required=True)
    cav = c.sub("average")
    kind = cav.choice(avt, "kind", ("polynomial", "sinusoids"), required=True)
    if kind == "polynomial":
        for k in ("offset", "amplitude", "omega", "phase"):
            if k in avt:
                cav.fail(k, "only applies to kind = \"sinusoids\"")
        coeffs = cav.array(avt, "coefficients", (m, None), required=True, what=f"one row per DOF ({m})",
                           by_agents=True)
        average = Polynomial(coeffs)
    else:
        if "coefficients" in avt:
            cav.fail("coefficients", "only applies to kind = \"polynomial\"")
        amp = cav.array(avt, "amplitude", (m, None), required=True, what=f"one row per DOF ({m})", by_agents=True)
        K = amp.shape[1]
        omega = cav.array(avt, "omega", (m, K), required=True, what="same shape as amplitude", by_agents=True)
        phase = cav.array(avt, "phase", (m, K), default=np.zeros((m, K)), what="same shape as amplitude",
                          by_agents=True)
        offset = cav.array(avt, "offset", (m,), default=np.zeros(m), by_agents=True)
        average = Sinusoids(offset=offset, amplitude=amp, omega=omega, phase=phase)

    # [formation] (optional for a law without one: its module says FORMATION = False)
    has_formation = bool(getattr(controllers.REGISTRY.get(raw_kind), "FORMATION", True))
    ft = c.table(data, "formation", required=has_formation)
    cf = c.sub("formation")
    initial = cf.array(ft, "initial", (n - 1, m), required=has_formation, default=np.zeros((n - 1, m)),
                       what=f"count-1 rows q_i - q_(i+1) x {m} DOFs", by_agents=True)
    transitions = []
    raw_tr = ft.get("transitions", [])
    if not isinstance(raw_tr, list):
        got = "one table ([formation.transitions] has single brackets)" if isinstance(raw_tr, dict) else \
            _short(raw_tr)
        cf.fail("transitions", f"expected an array of tables ([[formation.transitions]], one per transition), "
                               f"got {got}")
    prev_end = None
    for i, tr in enumerate(raw_tr):
        if not isinstance(tr, dict):
            cf.fail(f"transitions[{i}]", f"expected a table (start, end, to), got {_short(tr)}")
    for i, tr in enumerate(raw_tr):
        ct = Checker(source, f"formation.transitions[{i}]", misfits=misfits)
        ct.unknown(tr, TRANSITION_KEYS)
        start = ct.number(tr, "start", required=True, nonneg=True)
        end = ct.number(tr, "end", required=True)
        if end <= start:
            ct.fail("end", f"{_fmt(end)} must be after start ({_fmt(start)})")
        if prev_end is not None and start < prev_end:
            ct.fail("start", f"{_fmt(start)} is before the end of transitions[{i - 1}] ({_fmt(prev_end)}): the "
                             "transitions must be in time order, one after another")
        to = ct.array(tr, "to", (n - 1, m), required=True, what=f"count-1 rows x {m} DOFs", by_agents=True)
        transitions.append(Transition(start=start, end=end, to=to))
        prev_end = end
    reference = Reference(average=average, formation=Formation(initial=initial, transitions=tuple(transitions)))

    obstacles = _obstacles(data, source)

    # [controller]
    ct_table = c.table(data, "controller", required=True)
    cc = c.sub("controller")
    ckind = cc.choice(ct_table, "kind", tuple(controllers.REGISTRY), required=True)
    module = controllers.get(ckind)
    cc.unknown(ct_table, module.KEYS)
    ctx = controllers.Context(n=n, m=m, timestep=timestep, duration=duration, joint_names=info.joint_names,
                              extra={"obstacles": obstacles, "integrator": integrator, "control": control,
                                     "control_period": control_period, "contacts": contacts, "floor": floor,
                                     "gravity": tuple(float(g) for g in gravity), "seed": seed,
                                     **_fitting(ca, initial_positions=q0, initial_velocities=v0)})
    params = module.parse_params(ct_table, n, m, cc, ctx)
    if ckind == "computed_torque" and not cc.misfitted():  # (not of stand-in gains)
        _check_ct_discrete_stability(cc, params, timestep, integrator, control, control_period)

    decomposition = _decomposition(data, c, module, ckind)

    # [estimate]
    et = c.table(data, "estimate")
    ce = c.sub("estimate")
    est_masses = ce.array(et, "masses", (n,), what="one per agent", positive=True, by_agents=True)
    _check_total_mass(ce, "masses", est_masses)
    est_model, est_notes = None, ()
    if "model" in et:
        est_name = ce.string(et, "model")
        est_model = resolve_agent_path(est_name, base_dir)
        try:
            est_info = inspect_agent(est_model, underactuated=underactuated, adaptation=adaptation.for_estimate())
        except ModelError as exc:
            if not est_model.exists():
                ce.fail("model", f"{exc}{not_found_hint(est_name, base_dir)}")
            ce.fail("model", str(exc))
        if est_info.dof != m or est_info.joint_types != info.joint_types:
            ce.misfit("model", f"{est_model}: its joints {list(est_info.joint_types)} do not match the agent's "
                               f"{list(info.joint_types)}", None)
        est_notes = est_info.compile_notes
    _check_body_scale(ce, "masses", est_masses, est_info if est_model is not None else info)
    from ..maths import disturbances as dist_mod

    estimate = EstimateConfig(masses=est_masses, model=est_model,
                              disturbance=dist_mod.parse_belief(et.get("disturbance"), ce), compile_notes=est_notes)
    disturbances = dist_mod.parse(data, source, functools.partial(Checker, misfits=misfits), n, m, timestep, seed)
    from ..maths import sensing as sensing_mod

    sensing = sensing_mod.parse(data, c, m, timestep, duration)
    if sensing is not None and control == "sampled" and abs(control_period - sensing.period) > 1e-12:
        c.sub("sensing").fail("rate", "with sensing the law runs at the sensor rate; sim.control_period "
                                      f"({_fmt(control_period)} s) must equal 1 / rate ({_fmt(sensing.period)} s)")

    # [output], [metrics]
    ot = c.table(data, "output")
    co = c.sub("output")
    output = OutputConfig(
        video=co.boolean(ot, "video", default=False),
        video_frame=co.choice(ot, "video_frame", ("world", "group"), default="world"),
        fps=co.integer(ot, "fps", default=30, minimum=1, maximum=240),
        width=co.integer(ot, "width", default=640, minimum=16, maximum=4096),
        height=co.integer(ot, "height", default=480, minimum=16, maximum=4096),
        rerun=co.boolean(ot, "rerun", default=True),
        log_every=co.integer(ot, "log_every", default=1, minimum=1),
    )
    nsteps = int(round(duration / timestep))
    if nsteps % output.log_every:
        co.fail("log_every", f"{output.log_every} does not divide the run's {nsteps} steps "
                             f"(duration / sim.timestep)")
    mt = c.table(data, "metrics")
    cm = c.sub("metrics")
    metrics = MetricsConfig(threshold=cm.positive(mt, "threshold", default=1e-3),
                            after=cm.number(mt, "after", default=None, nonneg=True))
    if metrics.after is not None and metrics.after >= duration:
        cm.fail("after", f"{_fmt(metrics.after)} must be before the end of the run ({_fmt(duration)} s)")

    sim = SimConfig(timestep=timestep, integrator=integrator, control=control, control_period=control_period,
                    gravity=tuple(float(g) for g in gravity), contacts=contacts, floor=floor,
                    fluid_density=fluid_density, fluid_viscosity=fluid_viscosity, memory=memory)
    agents = AgentsConfig(model=model_path, info=info, count=n, masses=masses, initial_positions=q0,
                          initial_velocities=v0, force_limits=force_limits, base_positions=base_positions,
                          adaptation=adaptation)
    resolved = _resolved(data, name, description, duration, seed, sim, agents, reference, ckind, ct_table,
                         estimate, output, metrics)
    resolved["obstacles"] = [ob.resolved() for ob in obstacles]
    resolved["decomposition"] = {"kind": decomposition}
    resolved["disturbances"] = [d.resolved() for d in disturbances.entries]
    if sensing is not None:
        resolved["sensing"] = sensing.resolved()
    if disturbances:
        resolved["estimate"]["disturbance"] = estimate.disturbance
    if force_limits is not None:
        resolved["agents"]["force_limits"] = force_limits.tolist()
    if base_positions is not None:
        resolved["agents"]["base_positions"] = base_positions.tolist()
    if adaptation.edits:
        resolved["agents"].update(adaptation.resolved())
    resolved = _without_none(resolved)
    return Scenario(name=name, description=description, duration=duration, seed=seed, sim=sim, agents=agents,
                    reference=reference, controller=ckind, controller_params=params, estimate=estimate,
                    output=output, metrics=metrics, source=Path(source) if source is not None else None,
                    resolved=resolved, obstacles=obstacles, disturbances=disturbances, sensing=sensing,
                    decomposition=decomposition)


class StepsError(ScenarioError):
    """``duration`` is not a whole number of ``sim.timestep`` steps: an error of both keys
    (``keys``), named after the one an override set (:func:`load_scenario`)."""

    def __init__(self, source, key, problem, *, keys=(), problems=None):
        super().__init__(source, key, problem)
        self.keys = tuple(keys)
        self.problems = dict(problems or {})  # key -> the problem said from that key's side


#: How far duration / sim.timestep may be from a whole number: floating-point division of two
#: decimal inputs is off by a few ulps (0.3 / 0.01 = 29.999999999999996, 1e-16 relative); 1e-9
#: relative (as for sim.control_period) is far above that and far below a step's fraction that
#: would move the run's last time (5e7 steps at most: under 0.05 of a step).
STEP_TOLERANCE = 1e-9


def _check_whole_steps(c: Checker, duration: float, timestep: float) -> None:
    """The run is ``duration / timestep`` steps: a fraction would be rounded to a run that ends
    elsewhere than ``duration`` (the last t of 50 s at 0.3 s steps would be 50.1)."""
    steps = duration / timestep
    if abs(steps - round(steps)) <= STEP_TOLERANCE * max(1.0, steps):
        return
    lo, hi = math.floor(steps) * timestep, math.ceil(steps) * timestep
    durations = f"{_fmt_short(lo)} or {_fmt_short(hi)}"
    problems = {
        "duration": f"{_fmt(duration)} s is not a whole number of sim.timestep = {_fmt(timestep)} s steps "
                    f"({steps:.5g}); use a multiple, e.g. {durations}",
        "sim.timestep": f"{_fmt(timestep)} s does not divide duration = {_fmt(duration)} s into whole steps "
                        f"({steps:.5g}); use a timestep that divides it{_divisors(duration, timestep)} or a "
                        f"duration of {durations}",
    }
    raise StepsError(c.source, "duration", problems["duration"], keys=("duration", "sim.timestep"),
                     problems=problems)


def _fmt_short(v: float) -> str:
    """``v`` with the float noise of a product dropped (49.8, not 49.800000000000004)."""
    return f"{float(f'{v:.10g}'):g}" if abs(v) < 1e6 else f"{v:.10g}"


def _divisors(duration: float, timestep: float) -> str:
    """" (e.g. A or B)": the timesteps nearest ``timestep`` below and above (within a factor 2)
    that make ``duration`` a whole number of steps, with the fewest significant digits (2, 3
    or 4) that find one; "" when none does."""
    found = []
    for below in (True, False):
        for digits in (2, 3, 4):
            unit = 10.0 ** (math.floor(math.log10(timestep)) - digits + 1)
            lo, hi = (timestep / 2, timestep) if below else (timestep, 2 * timestep)
            ks = range(math.ceil(lo / unit), math.floor(hi / unit) + 1)
            cands = [float(f"{k * unit:.{digits}g}") for k in (reversed(ks) if below else ks)]
            dt = next((x for x in cands if x != timestep and abs(duration / x - round(duration / x))
                       <= STEP_TOLERANCE * duration / x), None)
            if dt is not None:
                found.append(f"{dt:g}")
                break
    return f" (e.g. {' or '.join(found)})" if found else ""


def _decomposition(data: dict, c: Checker, module, ckind: str) -> str:
    """``[decomposition] kind``: "holonomic" (default) or "integrated" (the report's velocity
    form, q_L integrated from qdot_L); the latter only for laws that use q_L."""
    cd = c.sub("decomposition")
    kind = cd.choice(c.table(data, "decomposition"), "kind", ("holonomic", "integrated"), default="holonomic")
    if kind == "integrated" and not getattr(module, "DECOMPOSED", False):
        laws = ", ".join(k for k, mod in controllers.REGISTRY.items() if getattr(mod, "DECOMPOSED", False))
        cd.fail("kind", f"\"integrated\" only applies to laws in decomposed coordinates ({laws}); "
                        f"{ckind} never uses q_L")
    return kind


def _force_limits(at: dict, ca: Checker, n: int, m: int) -> np.ndarray | None:
    """``agents.force_limits`` (n, m): a number, one per DOF (m) or one row per agent (n, m);
    None when unset (or a misfit, collected)."""
    if "force_limits" not in at:
        return None
    lim = _numeric_array(at["force_limits"])
    if lim is None or not (lim.ndim == 0 or lim.shape in ((m,), (n, m))):
        problem = f"expected a number, a list of {m} (one per DOF) or {n} x {m}, got {_short(at['force_limits'])}"
        if lim is None:
            ca.fail("force_limits", problem)
        return ca.misfit("force_limits", problem, None)
    if not np.all(np.isfinite(lim)) or np.any(lim <= 0):
        ca.fail("force_limits", "limits must be positive and finite")
    return np.broadcast_to(lim, (n, m)).astype(float).copy()


def _fitting(ca: Checker, **values) -> dict:
    """The ``[agents]`` ``values`` (by key) that were no misfit: what a law's parser may check
    (:class:`formation_mj.controllers.Context` ``extra``), never a stand-in."""
    return {k: v for k, v in values.items() if not ca.misfitted(k)}


def _adaptation(at: dict, ca: Checker) -> Adaptation:
    """``agents.actuators``, ``agents.lock_joints``, ``agents.base``: how the file is adapted."""
    actuators = ca.choice(at, "actuators", ACTUATOR_MODES, default="as_is")
    base = ca.choice(at, "base", BASE_MODES, default="as_is")
    patterns = at.get("lock_joints", [])
    if not isinstance(patterns, list) or not all(isinstance(p, str) and p for p in patterns):
        ca.fail("lock_joints", f"expected a list of joint-name patterns (strings, * and ? as wildcards), "
                               f"got {_short(patterns)}")
    return Adaptation(actuators=actuators, lock_joints=tuple(patterns), base=base)


def _check_in_ranges(ca: Checker, q0: np.ndarray, info: AgentInfo) -> None:
    """Initial positions must lie inside the joints' ranges (MuJoCo would push them back with a
    limit constraint at the first step)."""
    if info.joint_ranges is None:
        return
    lo, hi = info.joint_ranges[:, 0], info.joint_ranges[:, 1]
    bad = np.argwhere((q0 < lo) | (q0 > hi))
    if bad.size:
        i, k = bad[0]
        ca.fail(f"initial_positions[{i}][{k}]", f"{_fmt(q0[i, k])} is outside the range [{_fmt(lo[k])}, "
                                                f"{_fmt(hi[k])}] of joint '{info.joint_names[k]}'")


def _obstacles(data: dict, source) -> tuple:
    """The top-level ``[[obstacles]]`` array: static world geoms (see :mod:`formation_mj.maths.obstacles`)."""
    raw = data.get("obstacles", [])
    if not isinstance(raw, list) or not all(isinstance(x, dict) for x in raw):
        Checker(source).fail("obstacles", "expected an array of tables ([[obstacles]])")
    out = []
    for k, ot in enumerate(raw):
        co = Checker(source, f"obstacles[{k}]")
        co.unknown(ot, OBSTACLE_KEYS)
        kind = co.choice(ot, "type", OBSTACLE_TYPES, required=True)
        pos = co.array(ot, "pos", (3,), required=True, what="world x, y, z of the centre")
        size = co.array(ot, "size", (SIZE_LEN[kind],), required=True, positive=True,
                        what=f"{kind}: {SIZE_MEANING[kind]}")
        rgba = co.array(ot, "rgba", (4,), default=np.array(DEFAULT_RGBA), what="red, green, blue, alpha")
        if np.any(rgba < 0) or np.any(rgba > 1):
            co.fail("rgba", "values must lie in [0, 1]")
        out.append(Obstacle(type=kind, pos=tuple(float(x) for x in pos), size=tuple(float(x) for x in size),
                            rgba=tuple(float(x) for x in rgba)))
    return tuple(out)


def _check_ct_discrete_stability(cc: Checker, params, h, integrator, control, period) -> None:
    """The linear error dynamics must be stable as the integrator (or the sampler) sees them."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # huge gains: inf/NaN, refused below
        _check_ct_pairs(cc, params, h, integrator, control, period)


def _check_ct_pairs(cc: Checker, params, h, integrator, control, period) -> None:
    for kp, kv in {(float(a), float(b)) for a, b in zip(params.kp.ravel(), params.kv.ravel())}:
        if control == "sampled":
            T = period
            Phi = np.array([[1 - T * T * kp / 2, T - T * T * kv / 2], [-T * kp, 1 - T * kv]])
            rho = max(abs(np.linalg.eigvals(Phi)))
            what = f"sampled every {_fmt(T)} s"
        else:
            lam = np.roots([1.0, kv, kp]) * h
            if integrator == "RK4":
                R = 1 + lam + lam ** 2 / 2 + lam ** 3 / 6 + lam ** 4 / 24
            elif integrator == "Euler":
                R = 1 + lam  # semi-implicit Euler is close to this for the damped oscillator
            else:
                R = 1 / (1 - lam)
            rho = max(abs(R))
            what = f"with {integrator} at sim.timestep {_fmt(h)}"
        if not rho < 1:  # (NaN, from gains so large that the amplification overflows, fails too)
            cc.fail("kp", f"kp = {_fmt(kp)}, kv = {_fmt(kv)} give unstable error dynamics {what} "
                          f"(amplification {rho:.3g} >= 1); lower the gains or the timestep")


def _without_none(v):
    """``v`` with every None-valued table key left out (recursively): a resolved scenario says
    "unset" (``metrics.after``, an endless disturbance's ``end``) by the key's absence, as a TOML
    file does (TOML has no null), so the run's JSON "scenario" loads back with
    :func:`scenario_from_dict` and converts to TOML as it is."""
    if isinstance(v, dict):
        return {k: _without_none(x) for k, x in v.items() if x is not None}
    if isinstance(v, list):
        return [_without_none(x) for x in v]
    return v


def _absolute(path) -> str:
    """A model file's path as the run's JSON keeps it: absolute (a relative one, resolved against
    the folder the scenario was loaded from, would name another file once the JSON is read
    elsewhere; an absolute one is kept as it is, so that it loads back to the same Path)."""
    return str(Path(path).absolute())


def _plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


_MEMORY_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
#: The smallest arena sim.memory accepts; far above any model's fixed needs, far below what a
#: crowded scene needs.
MEMORY_MIN = 2**20


def _memory(cs: Checker, table: dict) -> int | None:
    """``sim.memory``: MuJoCo's arena in MJCF's ``<size memory>`` syntax ("512M", "2G", or an
    integer number of bytes); None when absent (formation_mj sizes it, see builder.arena_bytes)."""
    if "memory" not in table:
        return None
    v = table["memory"]
    if isinstance(v, int) and not isinstance(v, bool):
        nbytes = v
    elif isinstance(v, str) and (m := re.fullmatch(r"\s*([0-9]{1,15})\s*([KMGT]?)\s*", v.upper())):
        nbytes = int(m.group(1)) * _MEMORY_UNITS[m.group(2)]
    else:
        cs.fail("memory", f"{_short(v)} is not a size: a number of bytes or MJCF's form, e.g. \"512M\" or \"2G\"")
    if nbytes < MEMORY_MIN:
        cs.fail("memory", f"{_short(v)} is less than 1M")
    return nbytes


def _resolved(data, name, description, duration, seed, sim, agents, reference, ckind, ct_table, estimate,
              output, metrics) -> dict:
    avg = reference.average
    if isinstance(avg, Polynomial):
        average = {"kind": "polynomial", "coefficients": _plain(avg.coefficients)}
    else:
        average = {"kind": "sinusoids", "offset": _plain(avg.offset), "amplitude": _plain(avg.amplitude),
                   "omega": _plain(avg.omega), "phase": _plain(avg.phase)}
    out = {
        "name": name, "description": description, "duration": duration, "seed": seed,
        "sim": {k: _plain(v) for k, v in dataclasses.asdict(sim).items()
                if not (k.startswith("fluid_") and v == 0.0) and not (k == "memory" and v is None)},  # (only when used)
        "agents": {"model": _absolute(agents.model), "count": agents.count,
                   "masses": _plain(agents.masses) if agents.masses is not None
                   else [agents.info.total_mass] * agents.count,
                   "initial_positions": _plain(agents.initial_positions),
                   "initial_velocities": _plain(agents.initial_velocities)},
        "average": average,
        "formation": {"initial": _plain(reference.formation.initial),
                      "transitions": [{"start": t.start, "end": t.end, "to": _plain(t.to)}
                                      for t in reference.formation.transitions]},
        "controller": copy.deepcopy(ct_table),
        "output": dataclasses.asdict(output),
        "metrics": dataclasses.asdict(metrics),
    }
    est = {}
    if estimate.masses is not None:
        est["masses"] = _plain(estimate.masses)
    if estimate.model is not None:
        est["model"] = _absolute(estimate.model)
    out["estimate"] = est
    return out
