"""One agent = one MJCF file: parsing, checking and describing it.

An agent file holds exactly one root body under ``<worldbody>``; its joints are the
agent's configuration q_i (slide and hinge joints only, so nq = nv = m), and it has one
actuator per DOF whose force is ``gain * gear * ctrl`` on exactly one joint.

Under-actuated agents (fewer actuators than DOFs, each still on its own joint, e.g. the
wheeled ``diff_drive.xml``) pass only with ``inspect_agent(path, underactuated=True)``, which
the scenario and the builder use for controllers that declare ``UNDERACTUATED = True``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import re
import sys
import warnings
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from ..errors import ModelError
from ..mujoco_warnings import captured
from .robots import AS_PUBLISHED, Adaptation, adapt, is_force_motor, transmission_name
from ..units import inertia_unit

ASSETS_DIR = Path(__file__).resolve().parents[2] / "assets"


class _JointKind(NamedTuple):
    name: str  # as info and the problems name it
    scalar: bool  # one coordinate (slide, hinge): the only kinds q_i may hold
    nq: int  # its width in qpos (a ball's and a free joint's quaternion is its last 4)


#: The joint kinds by mjtJoint value, the one table of them (the values as ints: a numpy
#: integer compared with a MuJoCo enum costs ~10 us).
_JOINT_KINDS = {
    int(mujoco.mjtJoint.mjJNT_SLIDE): _JointKind("slide", True, 1),
    int(mujoco.mjtJoint.mjJNT_HINGE): _JointKind("hinge", True, 1),
    int(mujoco.mjtJoint.mjJNT_BALL): _JointKind("ball", False, 4),
    int(mujoco.mjtJoint.mjJNT_FREE): _JointKind("free", False, 7),
}


@dataclasses.dataclass(frozen=True)
class AgentInfo:
    """What formation_mj knows about one agent file (as adapted, see :mod:`formation_mj.model.robots`).

    Attributes:
        path: the MJCF file.
        dof: m, the number of DOFs (= joints; = actuators unless under-actuated).
        joint_names, joint_types: per DOF, in qpos order.
        actuator_names: in actuator order.
        act_dof: (n_act,) the local DOF that actuator k drives.
        ctrl_gain: (m,) joint force per unit ctrl of the actuator on each DOF (gear * gain),
            indexed by DOF (0 on a DOF without actuator).
        body_names, body_masses: the bodies of the agent and their masses (kg).
        total_mass: sum of body_masses.
        constant_inertia: True when every joint is a slide joint, so M_i does not depend on
            q_i (the bodies only translate).
        ctrlrange: (m, 2) per actuator, or None when no actuator is ctrl-limited.
        joint_ranges: (m, 2) per DOF, (-inf, inf) where the joint is not limited.
        joint_bodies: (m,) the body each DOF moves; dof_labels: (m,) its joint's name (with the DOF's
            index for ball and free joints).
        armature, damping, frictionloss: (m,) per DOF (the actuators' armature and damping included).
        force_range: (m, 2) the joint force each DOF's actuator can apply (ctrlrange, forcerange
            and actuatorfrcrange together), (-inf, inf) where unlimited.
        inertia_diag: (m,) the diagonal of the joint-space inertia M at qpos0.
        inertia_min: the smallest eigenvalue of M at qpos0 (the lightest direction).
        adaptation: how the file was adapted; notes: what the adaptation changed;
        warnings: where the controllers cannot model the plant; problems: why the agent cannot
            be used (empty for a usable agent); compile_notes: what MuJoCo's compiler warned of.
    """

    path: Path
    dof: int
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    actuator_names: tuple[str, ...]
    act_dof: np.ndarray
    ctrl_gain: np.ndarray
    body_names: tuple[str, ...]
    body_masses: np.ndarray
    total_mass: float
    constant_inertia: bool
    ctrlrange: np.ndarray | None
    ignored_options: tuple[str, ...] = ()  # <option> settings of the file (the scenario's [sim] governs)
    joint_ranges: np.ndarray | None = None
    joint_bodies: tuple[str, ...] = ()
    dof_labels: tuple[str, ...] = ()
    armature: np.ndarray | None = None
    damping: np.ndarray | None = None
    frictionloss: np.ndarray | None = None
    force_range: np.ndarray | None = None
    adaptation: Adaptation = AS_PUBLISHED
    notes: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    problems: tuple[str, ...] = ()
    #: what MuJoCo's compiler warned of (Python UserWarnings, e.g. a deprecated compiler
    #: attribute), one line each (:func:`compile_notes`): ``info`` and ``run`` print them as notes
    compile_notes: tuple[str, ...] = ()
    #: the compiled file's indices of ``actuator_names`` (its other actuators are not usable as they are)
    actuator_ids: tuple[int, ...] = ()
    #: the compiled agent file, for the inertia at qpos0 (computed when first asked for: a
    #: build needs neither, and the MjData it takes costs the bindings ~1.5 ms)
    model: object = dataclasses.field(default=None, repr=False, compare=False)

    def __getstate__(self) -> dict:
        """Pickled (a sweep job's scenario) with the inertia at qpos0 computed, without the
        compiled model (a worker needs neither the model nor a second MjData for it)."""
        self._inertia_at_qpos0  # noqa: B018  (computed, cached in __dict__)
        return {k: v for k, v in self.__dict__.items() if k != "model"} | {"model": None}

    @functools.cached_property
    def _inertia_at_qpos0(self) -> tuple:
        return _inertia(self.model) if self.model is not None else (None, float("nan"))

    @property
    def inertia_diag(self) -> np.ndarray | None:
        """(m,) the diagonal of the joint-space inertia M at qpos0."""
        return self._inertia_at_qpos0[0]

    @property
    def inertia_min(self) -> float:
        """The smallest eigenvalue of M at qpos0 (the lightest direction)."""
        return self._inertia_at_qpos0[1]

    @property
    def n_act(self) -> int:
        """The number of actuators (= dof when fully actuated)."""
        return len(self.actuator_names)

    @property
    def fully_actuated(self) -> bool:
        return self.n_act == self.dof

    def describe(self, *, timestep: float = 0.01, integrator: str = "RK4") -> str:
        """A human-readable summary, as printed by ``formation-mj info``: every change the
        adaptation made, per-joint ranges and passive terms, the inertia at qpos0, the largest
        stable gains at ``timestep``, warnings and every problem."""
        lines = [f"agent: {self.path}"]
        if self.adaptation.edits:
            a = self.adaptation
            lines.append(f"  adapted: actuators = {a.actuators}, lock_joints = {list(a.lock_joints)}, base = {a.base}")
        if self.notes:
            lines.append("  changes:")
            lines += [f"    - {n}" for n in self.notes]
        inertia = self._inertia_text()  # (first: its probe's M(qpos0) serves the joint table's M_kk too)
        lines += [
            f"  DOFs: {self.dof}",
            "  joints: " + ", ".join(f"{n} ({t})" for n, t in zip(self.joint_names, self.joint_types)),
        ]
        lines += self._joint_table()
        lines += [
            "  bodies: " + ", ".join(f"{n} {mass:.6g} kg" for n, mass in zip(self.body_names, self.body_masses)),
            f"  total mass: {self.total_mass:.6g} kg",
            "  actuators: " + self._actuator_text(),
            f"  inertia: {inertia}",
        ]
        lines += self._gain_lines(timestep, integrator)
        lines += [f"  note: {n}" for n in self.compile_notes]
        if self.ignored_options:
            lines.append(f"  <option> in the file: {', '.join(self.ignored_options)} (ignored: the scenario's [sim] "
                         "sets the composed model's options)")
        if self.warnings:
            lines.append("  warnings (what the controllers do not model):")
            lines += [f"    - {w}" for w in self.warnings]
        if self.problems:
            lines.append(f"  usable: no ({len(self.problems)} problem{'s' if len(self.problems) > 1 else ''}):")
            lines += [f"    - {p}" for p in self.problems]
        elif self.fully_actuated:
            lines.append("  usable: yes (fully actuated, one actuator per DOF)")
        else:
            lines.append(f"  usable: under-actuated ({_count(self.n_act, 'actuator')}, {_count(self.dof, 'DOF')}): "
                         "only with controllers that handle it (lawton)")
        return "\n".join(lines)

    def _actuator_text(self) -> str:
        """The force actuators on joints, then the file's other actuators (servos, tendon or site
        actuators: the problems say why each is not usable) by name and what they drive."""
        usable = ", ".join(
            f"{a or '(unnamed)'} -> {(self.dof_labels or self.joint_names)[d]} (force/ctrl {self.ctrl_gain[d]:.6g})"
            for a, d in zip(self.actuator_names, self.act_dof))
        model = self.model
        if model is None or model.nu == len(self.actuator_ids):
            return usable or "none"
        others = ", ".join(_actuator_target(model, a) for a in range(model.nu) if a not in self.actuator_ids)
        if not usable:
            return f"none usable as they are (see the problems): {others}"
        return f"{usable}; not usable as they are (see the problems): {others}"

    def _inertia_text(self) -> str:
        if self.constant_inertia:
            return "constant (slide joints only)"
        if self.model is not None and not self._probed_inertia_varies():
            return (f"treated as configuration-dependent (hinge joints: the controllers evaluate M(q) at every "
                    f"stage), though M(q) was the same at qpos0 and {_CONFIGURATIONS} random configurations")
        return "configuration-dependent"

    def _probed_inertia_varies(self) -> bool:
        """:func:`_inertia_varies`, its M(qpos0) handed to the qpos0 figures when they are not
        yet computed (one MjData for both)."""
        model = self.model
        if "_inertia_at_qpos0" in self.__dict__:
            return _inertia_varies(model)
        M0 = np.zeros((model.nv, model.nv))
        varies = _inertia_varies(model, M0=M0)
        self.__dict__["_inertia_at_qpos0"] = _inertia(model, M0)  # (the cached_property's own slot)
        return varies

    def _springs(self) -> tuple | None:
        """(stiffness, spring reference) per DOF of a hinge or slide joint, None when no joint has a spring."""
        model = self.model
        if model is None or not np.any(model.jnt_stiffness):
            return None
        k, ref = np.zeros(self.dof), np.zeros(self.dof)
        for d in range(self.dof):
            j = model.dof_jntid[d]
            if _JOINT_KINDS[int(model.jnt_type[j])].scalar:
                k[d], ref[d] = model.jnt_stiffness[j], model.qpos_spring[model.jnt_qposadr[j]]
        return k, ref

    def _joint_table(self) -> list:
        if self.joint_ranges is None or not self.dof:
            return []
        ctrl = ["-"] * self.dof  # the ctrl range of the actuator on each DOF, in its own units
        for a, d in enumerate(self.act_dof):
            ctrl[d] = _range(self.ctrlrange[a]) if self.ctrlrange is not None else "unlimited"
        springs = self._springs()  # (columns only when a joint has a spring: the controllers compensate it)
        rows = [("joint", "body", "range", "armature", "damping", "frictionloss")
                + (("stiffness", "springref") if springs else ()) + ("M_kk(qpos0)", "ctrl range", "force range")]
        for k in range(self.dof):
            rows.append((self.dof_labels[k], self.joint_bodies[k],
                         _range(self.joint_ranges[k]), f"{self.armature[k]:.4g}", f"{self.damping[k]:.4g}",
                         f"{self.frictionloss[k]:.4g}")
                        + ((f"{springs[0][k]:.4g}", f"{springs[1][k]:.4g}") if springs else ())
                        + (f"{self.inertia_diag[k]:.4g}", ctrl[k], _range(self.force_range[k])))
        widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
        return ["    " + "  ".join(v.ljust(w) for v, w in zip(r, widths)).rstrip() for r in rows]

    def _gain_lines(self, timestep: float, integrator: str) -> list:
        if not np.isfinite(self.inertia_min):
            return []
        lines = [f"  joint-space inertia at qpos0: smallest eigenvalue {self.inertia_min:.4g} "
                 f"({inertia_unit(self.joint_types)})"]
        kp = largest_stable_kp(timestep, integrator)
        if np.isinf(kp):
            lines.append(f"  largest stable gains at timestep {timestep:g} s ({integrator}): no bound "
                         "(implicit integration of the linear error dynamics)")
            return lines
        kv = 2 * np.sqrt(kp)
        lines += [
            f"  largest stable gains at timestep {timestep:g} s ({integrator}), critically damped (kv = 2 sqrt(kp)):",
            f"    as accelerations (computed_torque): kp < {kp:.4g} 1/s^2, kv < {kv:.4g} 1/s",
            f"    as joint forces on the lightest direction (M_min = {self.inertia_min:.4g}): "
            f"kp < {kp * self.inertia_min:.4g}, kv < {kv * self.inertia_min:.4g}",
        ]
        return lines


def _range(r) -> str:
    lo, hi = float(r[0]), float(r[1])
    if np.isinf(lo) and np.isinf(hi):
        return "unlimited"
    return f"[{lo:.4g}, {hi:.4g}]"


def _amplification(lam_h: np.ndarray, integrator: str) -> float:
    """Largest |R(lambda h)| of the integrator's one-step map on the test equation (as the
    scenario's stability check of computed torque computes it)."""
    if integrator == "RK4":
        R = 1 + lam_h + lam_h ** 2 / 2 + lam_h ** 3 / 6 + lam_h ** 4 / 24
    elif integrator == "Euler":
        R = 1 + lam_h
    else:
        R = 1 / (1 - lam_h)
    return float(np.max(np.abs(R)))


def largest_stable_kp(timestep: float, integrator: str = "RK4") -> float:
    """The largest kp (1/s^2) for which e'' + 2 sqrt(kp) e' + kp e = 0 (critically damped)
    stays stable under ``integrator`` at ``timestep``; inf for the implicit integrators."""
    if integrator not in ("RK4", "Euler"):
        return float("inf")
    lo, hi = 0.0, (10.0 / timestep) ** 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lam_h = -np.sqrt(mid) * timestep * np.ones(1)
        if _amplification(lam_h, integrator) < 1:
            lo = mid
        else:
            hi = mid
    return lo


def resolve_agent_path(model: str, base_dir: Path | None = None) -> Path:
    """Finds an agent file: a bare name in ``assets/`` (``point_mass``), a path (relative to
    ``base_dir``), or a bare file name of ``assets/`` (``point_mass.xml``) when ``base_dir`` has
    no file of that name (a folder of that name is no such file: the bundled one is used)."""
    candidate = Path(model).expanduser()
    bare = "/" not in model and "\\" not in model
    if candidate.suffix == "" and bare:
        bundled = ASSETS_DIR / f"{model}.xml"
        if bundled.exists():
            return bundled
    if not candidate.is_absolute() and base_dir is not None:
        candidate = Path(base_dir) / candidate
    if bare and candidate.suffix == ".xml" and (candidate.is_dir() or not candidate.exists()) \
            and (ASSETS_DIR / model).is_file():
        return ASSETS_DIR / model
    return candidate


def not_found_hint(model: str, base_dir: Path | None = None) -> str:
    """What to append to "file not found" for the agent ``model`` as written: the bundled names,
    with the closest one first when ``model`` is a bare name (or a file name) close to one; and,
    when ``model`` is a relative path not found from the scenario's folder ``base_dir`` but there
    from the current folder (a path typed from the shell), that it is taken from ``base_dir``."""
    import difflib

    names = bundled_agents()
    close = difflib.get_close_matches(Path(model).stem, names, n=1) if Path(model).parent == Path() else []
    listing = f"(bare names are looked up in assets/: {', '.join(names)})"
    return (f"; did you mean '{close[0]}'? {listing}" if close else f" {listing}") + _cwd_hint(model, base_dir)


def _cwd_hint(model: str, base_dir: Path | None) -> str:
    """"; relative paths are relative to ..." when ``model`` exists from the current folder only."""
    path = Path(model).expanduser()
    if base_dir is None or path.is_absolute() or (Path(base_dir) / path).exists() or not path.is_file():
        return ""
    return (f"; relative paths are relative to the scenario's folder {base_dir}; {model} exists from the current "
            f"folder: give it as an absolute path ({path.resolve()})")


def bundled_agents() -> list[str]:
    """Names of the agent files shipped in ``assets/``."""
    return sorted(p.stem for p in ASSETS_DIR.glob("*.xml"))


def parse_agent(path: Path, adaptation: Adaptation = AS_PUBLISHED) -> mujoco.MjSpec:
    """Parses a fresh MjSpec of one agent file (one per attach: a spec attaches once), adapted
    as ``adaptation`` says (see :mod:`formation_mj.model.robots`)."""
    return _parse(path, adaptation)[0]


def _parse(path: Path, adaptation: Adaptation):
    """(spec, outcome of the adaptation)."""
    from ..inputs import MAX_MODEL_BYTES, NotRegular, read_regular

    path = path if isinstance(path, Path) else Path(path)
    try:
        text = read_regular(path, limit=MAX_MODEL_BYTES).decode("utf-8")
    except NotRegular as exc:
        raise ModelError(path, str(exc)) from None
    except UnicodeDecodeError:
        raise ModelError(path, "unreadable: not UTF-8 text") from None
    if "<mujoco" not in text:
        raise ModelError(path, f"not an MJCF file: {not_mjcf_reason(text)}")
    names_files = _check_referenced_files(path, text)
    with captured() as warnings:  # MuJoCo's parser warnings: here, not in MUJOCO_LOG.TXT of the working directory
        try:
            spec = None if names_files else _spec_of_text(path, text, warnings)
            if spec is None:
                spec = mujoco.MjSpec.from_file(str(path))
        except Exception as exc:  # mujoco raises ValueError with a multi-line message
            raise ModelError(path, f"not valid MJCF: {_first_line(exc)}") from None
    for w in warnings:
        if "nan" in w.lower():
            raise ModelError(path, "a number in the file is NaN (MuJoCo: "
                                   f"{w.strip().splitlines()[0] if w.strip() else 'NaN'})")
        print(f"warning: {path}: MuJoCo: {w.strip()}", file=sys.stderr)
    return spec, adapt(spec, path, adaptation)


_PROLOG = re.compile(r"\A(?:\s+|<\?.*?\?>|<!--.*?-->|<!DOCTYPE[^>]*>)*", re.S)
_ROOT = re.compile(r"<\s*([A-Za-z_][\w.:-]*)")


def xml_root(text: str) -> str | None:
    """The root element's name of ``text`` when it reads as XML (after a BOM, the declaration,
    comments and a DOCTYPE), else None."""
    text = text.lstrip("\ufeff")
    root = _ROOT.match(text[_PROLOG.match(text).end():])
    return root.group(1) if root else None


def not_mjcf_reason(text: str) -> str:
    """Why ``text`` (with no ``<mujoco``) is not an agent file, as a user would want to hear it:
    empty, not XML, or XML of another root element (a URDF's <robot>, say)."""
    if not text.lstrip("\ufeff").strip():
        return "the file is empty (an agent file is MJCF XML: <mujoco>...</mujoco>)"
    root = xml_root(text)
    if root is None:
        return "not XML (an agent file is MJCF XML: <mujoco>...</mujoco>)"
    urdf = " (a URDF file: formation_mj reads MJCF)" if root == "robot" else ""
    return f"its root element is <{root}>, not <mujoco>{urdf}"


def _spec_of_text(path: Path, text: str, warnings: list):
    """The spec MjSpec.from_file would parse from ``path``, from its ``text`` read already, for a
    file that names no other file (nothing to resolve against the file's folder; its folder set
    as from_file sets it); None (then from_file) for text with a NUL or that does not parse,
    so that MuJoCo's own message names the problem as it always did."""
    if "\0" in text:
        return None
    try:
        spec = mujoco.MjSpec.from_string(text)
    except Exception:  # noqa: BLE001  (from_file says why)
        warnings.clear()
        return None
    name = str(path)
    spec.modelfiledir = name[:max(name.rfind("/"), name.rfind("\\")) + 1]  # (mjuu_getfiledir)
    return spec


#: Where an element can have a ``file`` attribute (XML: the name, optional white space, "="),
#: or a DTD entity can make one.
_FILE_ATTRIBUTE = re.compile(r"file\s*=|<!ENTITY")


def _check_referenced_files(path: Path, text: str) -> bool:
    """Every ``file=`` an MJCF element names (``<include>``, meshes, textures, height fields)
    that exists must be a regular file under the size cap: MuJoCo's own reader would block on
    a FIFO and read a device without end. (Where a name does not exist MuJoCo reports it.)
    Returns False when the text names no file (nor can, so that it is not parsed here)."""
    if _FILE_ATTRIBUTE.search(text) is None:
        return False
    import xml.etree.ElementTree as ET

    from ..inputs import MAX_MODEL_BYTES, NotRegular, check_regular

    try:
        root = ET.fromstring(text)
    except ET.ParseError:
        return True  # MuJoCo reports the syntax error with its line
    dirs = [path.parent]
    for comp in root.iter("compiler"):
        for key in ("assetdir", "meshdir", "texturedir"):
            if comp.get(key):
                dirs.append(path.parent / comp.get(key))
    for el in root.iter():
        name = el.get("file")
        if not name:
            continue
        for d in dirs:
            candidate = d / name
            if os.path.lexists(candidate):
                try:
                    check_regular(candidate, limit=MAX_MODEL_BYTES)
                except NotRegular as exc:
                    raise ModelError(path, f"<{el.tag} file=\"{name}\">: {exc}") from None
    return True


def root_body(spec: mujoco.MjSpec, path: Path) -> mujoco.MjsBody:
    """The agent's single root body (a direct child of the world body)."""
    roots = []
    body = spec.worldbody.first_body()
    while body is not None:
        roots.append(body)
        body = spec.worldbody.next_body(body)
    if len(roots) != 1:
        raise ModelError(path, f"an agent file needs exactly one root body under <worldbody>, found {len(roots)}")
    return roots[0]


def inspect_agent(path: Path, *, underactuated: bool = False, adaptation: Adaptation = AS_PUBLISHED) -> AgentInfo:
    """Parses, adapts, compiles and checks one agent file.

    Args:
        underactuated: accept fewer actuators than DOFs (at least one, each on its own joint);
            only for controllers that declare ``UNDERACTUATED = True``.
        adaptation: how the file is adapted (:class:`formation_mj.model.robots.Adaptation`).

    Raises:
        ModelError: naming the file and every reason the agent cannot be used (one line).
    """
    return inspected_agent(path, underactuated=underactuated, adaptation=adaptation)[0]


def inspected_agent(path: Path, *, underactuated: bool = False, adaptation: Adaptation = AS_PUBLISHED,
                    template: list | None = None) -> tuple[AgentInfo, mujoco.MjModel]:
    """As :func:`inspect_agent`, with the agent file's compiled model (the one checked: the
    builder needs it too, and a second parse and compile cost as much as the first) and, with
    ``template``, an uncompiled copy of the adapted spec appended to that list (the builder
    attaches it: a copy costs a fortieth of a second parse)."""
    parsed = _parse(path, adaptation)
    if template is not None:
        template.append(parsed[0].copy())  # (before the compile, which works on the spec)
    info, model = _examined(path, underactuated=underactuated, adaptation=adaptation, parsed=parsed)
    if info.problems:
        raise ModelError(Path(path), "; ".join(info.problems))
    return info, model


def examine_agent(path: Path, *, underactuated: bool = False, adaptation: Adaptation = AS_PUBLISHED) -> AgentInfo:
    """As :func:`inspect_agent`, but the problems are listed in ``AgentInfo.problems`` rather
    than raised (what ``formation-mj info`` prints). A file that cannot be read, parsed,
    compiled or that has not one root body still raises :class:`ModelError`."""
    return _examined(path, underactuated=underactuated, adaptation=adaptation)[0]


def _examined(path: Path, *, underactuated: bool, adaptation: Adaptation,
              parsed: tuple | None = None) -> tuple[AgentInfo, mujoco.MjModel]:
    """:func:`examine_agent`'s AgentInfo and the compiled model it was read from (``parsed``:
    :func:`_parse`'s result when the caller parsed the file already)."""
    path = path if isinstance(path, Path) else Path(path)
    spec, outcome = parsed if parsed is not None else _parse(path, adaptation)
    try:
        root_body(spec, path)
    except ModelError as exc:
        outcome.problems.insert(0, exc.reason)
    compiled_notes: list = []
    try:
        model = compile_spec(spec, notes=compiled_notes)
    except Exception as exc:
        reason = _missing_file(str(exc)) or f"does not compile: {_first_line(exc)}"
        if outcome.problems:  # (a problem that left a removed joint named: its echo is not repeated)
            reason = "; ".join(outcome.problems) + ("" if outcome.dangling else "; " + reason)
        raise ModelError(path, reason) from None
    info = _check_model(model, path, underactuated, problems=list(outcome.problems), renamed=outcome.renamed)
    return dataclasses.replace(info, ignored_options=option_settings(spec), adaptation=adaptation,
                               notes=tuple(outcome.notes), compile_notes=tuple(compiled_notes)), model


_OPENING = re.compile(r"Error opening file '(?P<path>[^']+)'")


def _missing_file(message: str) -> str | None:
    """MuJoCo's "Error: Error opening file 'PATH'" for a mesh, texture or height field that is not
    there, said as such (a robot collection fetched without its large meshes), with where the
    file's folders resolve; None for any other compile error."""
    found = _OPENING.search(message)
    if found is None or os.path.lexists(found["path"]):
        return None
    return (f"a file it names does not exist: {found['path']} (an asset of the file: meshdir, texturedir and "
            "assetdir are resolved against the agent file's folder)")


def option_settings(spec: mujoco.MjSpec) -> tuple[str, ...]:
    """The names of the ``<option>`` fields that ``spec`` sets to other than MuJoCo's defaults."""
    # MuJoCo's defaults are mj_defaultOption's (MjSpec() sets its option with it; an MjOption is
    # the cheaper to make). The fields are the properties of the option's class (read from the
    # class dict: no value is built to find them), compared as np.array_equal would, without
    # its cost (NaN is never equal).
    default, option = mujoco.MjOption(), spec.option
    names = sorted(k for k, v in vars(type(option)).items() if not k.startswith("_") and isinstance(v, property))
    return tuple(k for k in names if not _same_setting(getattr(option, k), getattr(default, k)))


def _same_setting(a, b) -> bool:
    """Whether two option values are np.array_equal (NaN never is)."""
    if type(a) is np.ndarray or type(b) is np.ndarray:
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.tolist() == b.tolist()
    return bool(a == b)


def _joint_label(model: mujoco.MjModel, j: int, renamed=()) -> str:
    name, body = model.joint(j).name, model.body(model.jnt_bodyid[j]).name
    on = f"body '{body}'" if body else f"the unnamed body {int(model.jnt_bodyid[j])}"
    if name in renamed:
        return f"(unnamed in the file, here '{name}') on {on}"
    return f"'{name}' (on {on})"


def _check_joints(model, problems, renamed=()) -> list:
    types = []
    for j in range(model.njnt):
        jtype = int(model.jnt_type[j])
        name = _JOINT_KINDS[jtype].name if jtype in _JOINT_KINDS else str(jtype)
        if name == "free":
            problems.append(f"joint {_joint_label(model, j, renamed)} is a free joint (a floating base); only slide and "
                            "hinge joints are supported: set agents.base = \"fixed\" (info: --base fixed) to fix the "
                            "base at base_positions")
        elif name == "ball":
            problems.append(f"joint {_joint_label(model, j, renamed)} is a ball joint; only slide and hinge joints are "
                            "supported (q_i must be a vector of m scalar coordinates)")
        types.append(name)
    return types


# The enum values as ints: a numpy integer compared with a MuJoCo enum costs ~10 us.
_JOINT_TRN = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
_WRENCH_TRN = (int(mujoco.mjtTrn.mjTRN_SITE), int(mujoco.mjtTrn.mjTRN_BODY))
_DYN_NONE, _GAIN_FIXED, _BIAS_NONE = int(mujoco.mjtDyn.mjDYN_NONE), int(mujoco.mjtGain.mjGAIN_FIXED), int(
    mujoco.mjtBias.mjBIAS_NONE)


def _check_actuators(model, problems):
    """(act_dof, ctrl_gain, joint-driving actuator indices) and the problems of each actuator."""
    m = model.nv
    act_dof, ctrl_gain, seen, good, wrench = [], np.zeros(m), {}, [], []
    kinds = {}  # actuators of one kind of problem, said in one line where the first of them was
    for a in range(model.nu):
        label = _name(model, _ACTUATOR, a) or f"#{a}"
        trn = int(model.actuator_trntype[a])
        if trn not in _JOINT_TRN:
            one = trn == _TENDON_TRN and _tendon_of_one_joint(model, int(model.actuator_trnid[a, 0]))
            _of_kind(kinds, problems, ("transmission", trn) + (("one joint",) if one else ()), label)
            if trn in _WRENCH_TRN:
                wrench.append(label)
            continue
        if int(model.actuator_dyntype[a]) != _DYN_NONE:
            _of_kind(kinds, problems, ("dynamics",), label)
            continue
        if int(model.actuator_gaintype[a]) != _GAIN_FIXED:
            _of_kind(kinds, problems, ("gain",), label)
            continue
        if int(model.actuator_biastype[a]) != _BIAS_NONE and np.any(model.actuator_biasprm[a]):
            _of_kind(kinds, problems, ("bias",), label)
            continue
        with np.errstate(over="ignore"):  # (an overflow is reported below, not warned about)
            gain = model.actuator_gainprm[a, 0] * model.actuator_gear[a, 0]
        if not np.isfinite(gain):  # (each is finite, _check_finite saw to that: their product overflowed)
            problems.append(f"actuator '{label}': gain * gear = {gain:g} is not a finite number")
            continue
        if gain == 0:
            problems.append(f"actuator '{label}' has zero gain or gear")
            continue
        jid = model.actuator_trnid[a, 0]
        if not _JOINT_KINDS[int(model.jnt_type[jid])].scalar:
            continue  # the joint is reported
        dof = model.jnt_dofadr[jid]
        if dof in seen:
            problems.append(f"actuators '{seen[dof]}' and '{label}' drive the same joint "
                            f"'{model.joint(model.dof_jntid[dof]).name}'; need one actuator per DOF")
            continue
        seen[dof] = label
        act_dof.append(dof)
        ctrl_gain[dof] = gain
        good.append(a)
    for kind, (at, labels) in kinds.items():
        problems[at] = _kind_problem(kind, labels)
    if wrench:
        problems.append(f"this robot is driven by site or body wrenches ({', '.join(wrench)}), as quadrotors and "
                        "thrusters are: such a robot cannot be an agent for the joint-space laws")
    return np.array(act_dof, dtype=int), ctrl_gain, good


def _of_kind(kinds: dict, problems: list, kind: tuple, label: str) -> None:
    """Counts actuator ``label`` under ``kind``; the first of a kind holds its place in ``problems``."""
    if kind not in kinds:
        kinds[kind] = (len(problems), [])
        problems.append(None)
    kinds[kind][1].append(label)


def _kind_problem(kind: tuple, labels: list) -> str:
    """One line for every actuator of one kind of problem (a Panda's seven position servos)."""
    one = len(labels) == 1
    who = f"actuator '{labels[0]}'" if one else "actuators " + ", ".join(f"'{x}'" for x in labels)
    hint = " (or set agents.actuators = \"torque\"; info: --actuators torque)"
    if kind[0] == "transmission":
        drives = transmission_name(kind[1])
        text = (f"{who} does not act on a joint (it drives {drives}); each actuator must drive one DOF" if one else
                f"{who} do not act on a joint (each drives {drives}); each actuator must drive one DOF")
        if kind[2:]:  # (a fixed tendon that moves one joint alone: the torque adaptation moves it there)
            text += (f" ({'its tendon moves one joint alone' if one else 'their tendons move one joint each'}: "
                     "set agents.actuators = \"torque\"; info: --actuators torque)")
        return text
    if kind[0] == "bias":
        return (f"{who} has a bias (position/velocity servo); use a motor{hint}" if one else
                f"{who} have a bias (position/velocity servos); use motors{hint}")
    what = "activation dynamics" if kind[0] == "dynamics" else "a non-fixed gain"
    return (f"{who} has {what}; use a force actuator (motor){hint}" if one else
            f"{who} have {what}; use force actuators (motors){hint}")


_TENDON_TRN = int(mujoco.mjtTrn.mjTRN_TENDON)


def _tendon_of_one_joint(model: mujoco.MjModel, t: int) -> bool:
    """Whether fixed tendon ``t`` moves one joint alone (every other coefficient 0) and has no
    actuator force range of its own: what ``actuators = "torque"`` moves onto the joint."""
    wraps = range(model.tendon_adr[t], model.tendon_adr[t] + model.tendon_num[t])
    return (not model.tendon_actfrclimited[t] and len(wraps) > 0
            and all(int(model.wrap_type[w]) == int(mujoco.mjtWrap.mjWRAP_JOINT) for w in wraps)
            and sum(model.wrap_prm[w] != 0 for w in wraps) == 1)


def _unlimited(m: int) -> np.ndarray:
    """(m, 2) rows (-inf, inf), as np.tile([-inf, inf], (m, 1)) makes them, at a third of its cost."""
    rng = np.empty((m, 2))
    rng[:, 0], rng[:, 1] = -np.inf, np.inf
    return rng


def _force_range(model, good, act_dof) -> np.ndarray:
    """(m, 2) joint-force limits per DOF from ctrlrange x gain x gear, forcerange x gear, actuatorfrcrange."""
    rng = _unlimited(model.nv)
    for a, dof in zip(good, act_dof):
        gain = model.actuator_gainprm[a, 0] * model.actuator_gear[a, 0]
        if model.actuator_ctrllimited[a]:
            rng[dof] = np.sort(model.actuator_ctrlrange[a] * gain)
        if model.actuator_forcelimited[a]:
            f = np.sort(model.actuator_forcerange[a] * model.actuator_gear[a, 0])
            rng[dof] = max(rng[dof, 0], f[0]), min(rng[dof, 1], f[1])
    for j in range(model.njnt):
        if model.jnt_actfrclimited[j] and _JOINT_KINDS[int(model.jnt_type[j])].scalar:
            dof = model.jnt_dofadr[j]
            rng[dof] = max(rng[dof, 0], model.jnt_actfrcrange[j, 0]), min(rng[dof, 1], model.jnt_actfrcrange[j, 1])
    return rng


def _warnings(model, names) -> list:
    out = []
    fl = np.flatnonzero(model.dof_frictionloss > 0)
    if fl.size:
        out.append("dry friction (frictionloss) on " + ", ".join(f"{names[k]} {model.dof_frictionloss[k]:.4g}"
                                                                for k in fl)
                   + ": a constraint force the model terms leave out, so computed torque settles off target")
    lim = np.flatnonzero(model.jnt_limited)
    if lim.size:
        out.append("joint limits on " + ", ".join(names[model.jnt_dofadr[j]] for j in lim)
                   + ": constraint forces when a joint reaches its range, which no law models (keep references "
                   "inside the ranges)")
    if model.ntendon and model.tendon_limited.any():
        out.append("tendon limits: constraint forces no law models")
    colliding = np.flatnonzero(((model.geom_contype != 0) | (model.geom_conaffinity != 0))
                               & (model.geom_bodyid != 0))  # (the world's geoms, a floor, are not attached)
    if colliding.size:
        out.append(f"{colliding.size} geom(s) can collide (contype/conaffinity): only with sim.contacts = true "
                   "(off by default), and then contacts between links, agents and the floor are forces no law models")
    return out


def _check_model(model: mujoco.MjModel, path: Path, underactuated: bool = False, problems=None,
                 renamed=()) -> AgentInfo:
    problems = [] if problems is None else problems
    if model.njnt == 0:
        problems.append("the agent has no joints, so no DOFs to control")
    types = _check_joints(model, problems, renamed)
    m = model.nv
    if model.neq:
        problems.append(f"equality constraints couple the agent's DOFs ({'; '.join(_equalities(model))}); an agent "
                        "must be fully actuated and unconstrained (lock the coupled joints with agents.lock_joints)")
    act_dof, ctrl_gain, good = _check_actuators(model, problems)
    if model.njnt and model.nu != m and not (underactuated and 1 <= model.nu < m):
        bare = _joints_without_actuator(model)
        which = f"; no actuator on joint{'s' if len(bare) > 1 else ''} {', '.join(bare)}" if bare else ""
        named = [b[1:-1] for b in bare if b.startswith("'")]
        if named and len(named) < m:  # (e.g. dm_control's hopper: its planar root 'rootx', 'rootz', 'rooty')
            which += f"; or lock {'them' if len(named) > 1 else 'it'}: agents.lock_joints = " \
                     f"[{', '.join(chr(34) + b + chr(34) for b in named)}]"
        problems.append(f"not fully actuated: {_count(m, 'DOF')} but {_count(model.nu, 'actuator')} "
                        f"(need one per DOF{which})")
    wrench = [p for p in problems if p.startswith("this robot is driven by site or body wrenches")]
    if wrench:  # the plain statement first: the other problems follow from it
        problems.remove(wrench[0])
        problems.insert(0, wrench[0])
    limited = model.actuator_ctrllimited[good].astype(bool) if good else np.zeros(0, bool)
    ctrlrange = model.actuator_ctrlrange[good].copy() if limited.any() else None
    if ctrlrange is not None:
        ctrlrange[~limited] = (-np.inf, np.inf)
    _check_finite(model, path)
    bodies = range(1, model.nbody)
    masses = np.array([model.body_mass[b] for b in bodies])
    if not (model.body_mass[1:] >= 0).all() or masses.sum() <= 0:
        problems.append("the agent has no mass")
    dof_names = [_name(model, _JOINT, model.dof_jntid[k]) for k in range(m)]
    jr = _unlimited(m)
    for j in range(model.njnt):
        if model.jnt_limited[j] and types[j] in ("slide", "hinge"):
            jr[model.jnt_dofadr[j]] = model.jnt_range[j]
    armature, damping = model.dof_armature.copy(), model.dof_damping.copy()
    for a in good:  # the actuators' own rotor inertia and damping act on their joint
        dof = model.jnt_dofadr[model.actuator_trnid[a, 0]]
        if hasattr(model, "actuator_armature"):
            armature[dof] += model.actuator_armature[a] * model.actuator_gear[a, 0] ** 2
            damping[dof] += model.actuator_damping[a] * model.actuator_gear[a, 0] ** 2
    return AgentInfo(
        path=path,
        dof=m,
        joint_names=tuple(_name(model, _JOINT, j) for j in range(model.njnt)),
        joint_types=tuple(types),
        actuator_names=tuple(_name(model, _ACTUATOR, a) for a in good),
        actuator_ids=tuple(int(a) for a in good),
        act_dof=act_dof,
        ctrl_gain=ctrl_gain,
        body_names=tuple(_name(model, _BODY, b) for b in bodies),
        body_masses=masses,
        total_mass=float(masses.sum()),
        constant_inertia=all(t == "slide" for t in types),
        ctrlrange=ctrlrange,
        joint_ranges=jr,
        joint_bodies=tuple(_name(model, _BODY, model.jnt_bodyid[model.dof_jntid[k]]) for k in range(m)),
        dof_labels=tuple(_dof_label(model, k) for k in range(m)),
        armature=armature,
        damping=damping,
        frictionloss=model.dof_frictionloss.copy(),
        force_range=_force_range(model, good, act_dof),
        model=model,
        warnings=tuple(_warnings(model, dof_names)),
        problems=tuple(problems),
    )


_JOINT, _ACTUATOR, _BODY = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_BODY


_EQ_KINDS = {int(mujoco.mjtEq.mjEQ_CONNECT): "connect", int(mujoco.mjtEq.mjEQ_WELD): "weld",
             int(mujoco.mjtEq.mjEQ_JOINT): "joint", int(mujoco.mjtEq.mjEQ_TENDON): "tendon"}


def _equalities(model: mujoco.MjModel) -> list[str]:
    """Each equality constraint in words, with the joints it couples: a connect or weld by its
    bodies and the joints between them in the tree (the ones to lock, all of them, for it to go)."""
    out = []
    for e in range(model.neq):
        kind = _EQ_KINDS.get(int(model.eq_type[e]), "flex or distance")
        name = _name(model, mujoco.mjtObj.mjOBJ_EQUALITY, e)
        label = f"'{name}': " if name else ""
        ids, objtype = (int(model.eq_obj1id[e]), int(model.eq_obj2id[e])), int(model.eq_objtype[e])
        if kind in ("joint", "tendon"):
            of = _JOINT if kind == "joint" else mujoco.mjtObj.mjOBJ_TENDON
            names = [_name(model, of, i) for i in ids if i >= 0]
            out.append(f"{label}{kind}s {' and '.join(names)}" if len(names) == 2 else f"{label}{kind} {names[0]} fixed")
        elif kind in ("connect", "weld"):
            bodies = [max(i, 0) if objtype != int(mujoco.mjtObj.mjOBJ_SITE) else int(model.site_bodyid[i])
                      for i in ids]
            ends = " and ".join(f"'{_name(model, _BODY, b) or 'world'}'" for b in bodies)
            through = _joints_between(model, *bodies)
            out.append(f"{label}{kind} of bodies {ends}" + (f" (a loop through {', '.join(through)})" if through else ""))
        else:
            out.append(f"{label}{kind}")
    return out


def _joints_between(model: mujoco.MjModel, a: int, b: int) -> list[str]:
    """The joints on the body-tree path between bodies a and b, in the order the path meets them."""
    def chain(body):
        up = [body]
        while body:
            body = int(model.body_parentid[body])
            up.append(body)
        return up
    ca, cb = chain(a), chain(b)
    common = next(x for x in ca if x in cb)
    path = ca[:ca.index(common)] + cb[:cb.index(common)]
    return [_name(model, _JOINT, j) for body in path
            for j in range(model.body_jntadr[body], model.body_jntadr[body] + model.body_jntnum[body])]


def _count(n: int, noun: str) -> str:
    """"1 actuator", "2 actuators"."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _joints_without_actuator(model: mujoco.MjModel) -> list[str]:
    """The slide and hinge joints no actuator's transmission names (quoted, in file order; an
    unnamed one by its index): the ones an under-actuated agent lacks."""
    driven = {int(model.actuator_trnid[a, 0]) for a in range(model.nu)
              if int(model.actuator_trntype[a]) in _JOINT_TRN}
    return [f"'{_name(model, _JOINT, j)}'" if _name(model, _JOINT, j) else f"#{j} (unnamed)"
            for j in range(model.njnt) if _JOINT_KINDS[int(model.jnt_type[j])].scalar and j not in driven]


def _actuator_target(model: mujoco.MjModel, a: int) -> str:
    """'NAME -> what it drives' (a joint by name, else the transmission's kind and target)."""
    label = _name(model, _ACTUATOR, a) or f"#{a}"
    trn, target = int(model.actuator_trntype[a]), int(model.actuator_trnid[a, 0])
    if trn in _JOINT_TRN:
        return f"{label} -> {_name(model, _JOINT, target)}"
    kind = {int(mujoco.mjtTrn.mjTRN_TENDON): (mujoco.mjtObj.mjOBJ_TENDON, "tendon"),
            int(mujoco.mjtTrn.mjTRN_SITE): (mujoco.mjtObj.mjOBJ_SITE, "site"),
            int(mujoco.mjtTrn.mjTRN_BODY): (mujoco.mjtObj.mjOBJ_BODY, "body")}.get(trn)
    if kind is None or target < 0:
        return f"{label} -> {transmission_name(trn)}"
    return f"{label} -> {kind[1]} '{_name(model, kind[0], target)}'"


def _name(model: mujoco.MjModel, kind, i) -> str:
    """``model.joint(i).name`` (and so on for ``kind``) at a third of its cost: mj_id2name
    builds no view of the element ('' for an unnamed one, as the view's name)."""
    return mujoco.mj_id2name(model, kind, int(i)) or ""


def _dof_label(model: mujoco.MjModel, k: int) -> str:
    """The joint's name, with the DOF's index within the joint for ball and free joints."""
    j = model.dof_jntid[k]
    first = model.jnt_dofadr[j]
    multi = (model.jnt_dofadr[j + 1] if j + 1 < model.njnt else model.nv) - first > 1
    name = _name(model, _JOINT, j)
    return f"{name}[{k - first}]" if multi else name


_CONFIGURATIONS = 16


def _inertia_varies(model: mujoco.MjModel, *, M0: np.ndarray | None = None) -> bool:
    """Whether the joint-space inertia differs (beyond 1e-12 relative) between qpos0 and any of
    :data:`_CONFIGURATIONS` configurations drawn (a fixed seed: the answer is reproducible) in
    the joints' ranges, +-pi for an unlimited hinge, +-1 m for an unlimited slide, any
    orientation for a ball or free joint.

    ``M0``: an (nv, nv) array that receives M at qpos0 (for :func:`_inertia`: the two share
    this probe's MjData)."""
    rng = np.random.default_rng(0)
    d = mujoco.MjData(model)
    M0 = np.zeros((model.nv, model.nv)) if M0 is None else M0
    M = np.zeros((model.nv, model.nv))
    with no_control_callback():
        mujoco.mj_forward(model, d)
        mujoco.mj_fullM(model, d, M0)
        for _ in range(_CONFIGURATIONS):
            d.qpos[:] = model.qpos0
            for j in range(model.njnt):
                a, kind = int(model.jnt_qposadr[j]), _JOINT_KINDS[int(model.jnt_type[j])]
                if kind.scalar:
                    span = np.pi if kind.name == "hinge" else 1.0
                    lo, hi = model.jnt_range[j] if model.jnt_limited[j] else (-span, span)
                    d.qpos[a] = rng.uniform(lo, hi)
                else:
                    w = kind.nq
                    quat = rng.normal(size=4)
                    d.qpos[a + w - 4:a + w] = quat / np.linalg.norm(quat)
            mujoco.mj_forward(model, d)
            mujoco.mj_fullM(model, d, M)
            if not np.allclose(M, M0, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(M0).max())):
                return True
    return False


def _inertia(model: mujoco.MjModel, M0: np.ndarray | None = None):
    """(diagonal, smallest eigenvalue) of the joint-space inertia at qpos0 (``M0``, (nv, nv),
    when the caller has it: :func:`_inertia_varies` computed it; else computed here)."""
    if model.nv == 0:
        return np.zeros(0), float("nan")
    M = M0
    if M is None:
        d = mujoco.MjData(model)
        with no_control_callback():
            mujoco.mj_forward(model, d)
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, d, M)
    return np.diag(M).copy(), float(np.linalg.eigvalsh(M)[0])


#: Compiled model fields that must hold finite numbers (MuJoCo accepts "nan" in the XML).
_FINITE_FIELDS = ("body_mass", "body_inertia", "body_pos", "body_quat", "body_ipos", "body_iquat", "jnt_axis",
                  "jnt_pos", "dof_damping", "dof_armature", "dof_frictionloss", "qpos0", "qpos_spring", "jnt_stiffness",
                  "actuator_gear", "actuator_gainprm", "actuator_biasprm", "actuator_ctrlrange",
                  "actuator_forcerange", "geom_size", "geom_pos", "geom_quat")
_RANGE_FIELDS = ("actuator_ctrlrange", "actuator_forcerange")


def _check_finite(model: mujoco.MjModel, path: Path) -> None:
    # One test over every field's values (unlimited ranges may be +-inf) and, only when it
    # fails, the field by field search for the first bad value (the message).
    present = [(f, a) for f, a in ((f, getattr(model, f, None)) for f in _FINITE_FIELDS) if a is not None]
    finite = [a for f, a in present if f not in _RANGE_FIELDS]
    ranges = [a for f, a in present if f in _RANGE_FIELDS]
    if (np.isfinite(np.concatenate(finite, axis=None, dtype=float)).all() if finite else True) and not (
            np.isnan(np.concatenate(ranges, axis=None, dtype=float)).any() if ranges else False):
        return
    for field in _FINITE_FIELDS:
        values = getattr(model, field, None)
        if values is None:
            continue
        arr = np.asarray(values, dtype=float)
        if field in _RANGE_FIELDS:
            bad = np.isnan(arr)  # unlimited ranges may be +-inf
        else:
            bad = ~np.isfinite(arr)
        if np.any(bad):
            raise ModelError(path, f"{field.replace('_', ' ', 1)} holds a value that is not a finite number "
                                   f"({arr[bad].ravel()[0]:g}); check the file's numbers")


@contextlib.contextmanager
def no_control_callback():
    """Suspends the process-global ``mjcb_control`` (the compiler runs a forward pass, and a
    Python callback cannot be handed the model under construction)."""
    previous = mujoco.get_mjcb_control()
    if previous is None:
        yield
        return
    mujoco.set_mjcb_control(None)
    try:
        yield
    finally:
        mujoco.set_mjcb_control(previous)


def compile_spec(spec: mujoco.MjSpec, *, notes: list | None = None) -> mujoco.MjModel:
    """``spec.compile()`` with any control callback suspended.

    MuJoCo's compiler warns of some things with Python UserWarnings (``settotalmass`` is
    deprecated): with ``notes`` (a list) they are appended to it as one line each
    (:func:`compile_notes`), for the caller to report as its own notes, instead of Python's
    default print of this file's path and source line."""
    if notes is None:
        with no_control_callback():
            return spec.compile()
    with compile_warnings(notes), no_control_callback():
        return spec.compile()


@contextlib.contextmanager
def compile_warnings(notes: list, *, only=None):
    """Within it, the UserWarnings of MuJoCo's compiler are appended to ``notes`` as one line
    each (:func:`compile_notes`, no line twice) instead of being shown; any other warning is
    shown as it would have been.

    ``only``: the notes to take (a block where a library compiles an agent file whose notes
    are known, mujoco.sysid's rollouts: its other UserWarnings are not the compiler's)."""
    with warnings.catch_warnings(record=True) as caught:  # (the filters in force still apply)
        yield notes
    for w in caught:  # (after the block: shown through the caller's filters)
        lines = compile_notes([w.message]) if issubclass(w.category, UserWarning) else None
        if lines is not None and (only is None or set(lines) <= set(only)):
            notes.extend(n for n in lines if n not in notes)
        else:  # (not the compiler's: as it would have been shown)
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)


_DEPRECATED = re.compile(r"^(?P<what>.+?) is deprecated(?: and will be removed in a future release)?"
                         r"(?:\s*[:;,.]\s*(?P<advice>.*))?$", re.S)


def compile_notes(messages) -> list[str]:
    """MuJoCo's compile-time warnings as notes about the file, one line each:
    "compiler attribute 'settotalmass' is deprecated and will be removed in a future release:
    scale the masses ..." -> "the agent file uses compiler attribute 'settotalmass', which
    MuJoCo deprecates (it will be removed in a future release): scale the masses ..."."""
    out = []
    for msg in messages:
        text = " ".join(str(msg).split()).rstrip(".")
        if not text:
            continue
        dep = _DEPRECATED.match(text)
        if dep:
            later = " (it will be removed in a future release)" if "future release" in text else ""
            advice = f": {dep['advice']}" if dep["advice"] else ""
            text = f"the agent file uses {dep['what']}, which MuJoCo deprecates{later}{advice}"
        else:
            text = f"MuJoCo's compiler warns: {text}"
        out.append(text)
    return out


def _first_line(exc: BaseException) -> str:
    """MuJoCo's multi-line message on one line: its first line with the reason that follows
    it (a parse error's first line is only ``XML parse error 7:``; the reason and the line
    number are on the next one)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    if not lines:
        return type(exc).__name__
    xml = _TINYXML.search(" ".join(lines[1:2]))
    if lines[0].startswith("XML parse error") and xml:
        what = xml["error"].removeprefix("XML_ERROR_").replace("_", " ").lower()
        where = f" (in <{xml['element']}>)" if xml["element"] else ""
        return f"XML parse error at line {xml['line']}: {what}{where}"
    text = lines[0] if len(lines) == 1 else (f"{lines[0]} {lines[1]}" if lines[0].endswith(":")
                                             else f"{lines[0]} ({lines[1]})")
    return text if len(text) <= 300 else text[:297] + "..."


#: tinyxml2's detail line of an XML parse error, as MuJoCo passes it on.
_TINYXML = re.compile(r"Error=(?P<error>\w+).*?Line number=(?P<line>\d+)(?::\s*XMLElement name=(?P<element>[\w:.-]+))?")
