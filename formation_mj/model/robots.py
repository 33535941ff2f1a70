"""Published robot files as agents: the edits made to a file when a scenario is built.

A robot file as published (MuJoCo Menagerie, dm_control) is rarely an agent as formation_mj
needs one (:mod:`formation_mj.model.agents`): its actuators are position servos, it has a gripper
whose fingers are coupled by an equality constraint, or a floating base. Rather than asking
for a derived file to maintain, the scenario says how the file is adapted when it is parsed
(``[agents]`` keys ``actuators``, ``lock_joints``, ``base``; ``formation-mj info --actuators
torque --lock PATTERN --base fixed``), and every edit is recorded as a note that ``info`` shows.

The edits, on a freshly parsed :class:`mujoco.MjSpec`:

* always: asset file paths (``meshdir``, ``texturedir``, ``assetdir``) are made absolute
  against the original file's folder (``<include>`` is resolved by MuJoCo's parser, against the
  same folder), so the composed model finds them from any working directory; unnamed joints
  get a name derived from their body (the composed model looks joints up by name);
* ``lock_joints``: the joints whose names match a glob pattern are removed, which welds their
  bodies to the parents where qpos0 has them; equality constraints, fixed tendons, actuators
  and sensors that involve only locked joints go with them, and so do connect and weld
  constraints between two bodies that every joint between them being locked welds together
  (a gripper's closed four-bar loop);
* ``base = "fixed"``: the root body's free joint is removed (the body stays where qpos0 has it,
  relative to the agent's ``base_positions``);
* ``actuators = "torque"``: every actuator that drives one joint and is not already a force
  motor becomes one (unit gain and gear, ctrl = joint force); its force range is the joint's
  ``actuatorfrcrange`` and/or the actuator's ``forcerange`` (times its gear) where given, else
  unlimited. Everything else a servo carries (ctrlrange in joint units, often from a default
  class, gains, biases, activation dynamics, ``inheritrange``) is reset; the actuator's own
  armature and damping are physical and kept; an actuator on a fixed tendon that moves one
  joint alone is first moved onto that joint (gear times the tendon's coefficient);
* whenever anything is edited, keyframes are dropped (their qpos and ctrl are sized for the
  file as published; a scenario sets its own initial state); the note gives each one's values
  on the joints the agent keeps, for ``initial_positions``.
"""

from __future__ import annotations

import dataclasses
import fnmatch
from pathlib import Path

import mujoco
import numpy as np

ACTUATOR_MODES = ("as_is", "torque")
BASE_MODES = ("as_is", "fixed")

_JOINT_TRN = (mujoco.mjtTrn.mjTRN_JOINT, mujoco.mjtTrn.mjTRN_JOINTINPARENT)
_TRN_NAMES = {
    int(mujoco.mjtTrn.mjTRN_TENDON): "a tendon", int(mujoco.mjtTrn.mjTRN_SITE): "a site (a wrench at a site)",
    int(mujoco.mjtTrn.mjTRN_BODY): "a body (adhesion)", int(mujoco.mjtTrn.mjTRN_SLIDERCRANK): "a slider-crank",
}


@dataclasses.dataclass(frozen=True)
class Adaptation:
    """How an agent file is adapted when it is parsed (the default: used as published).

    Attributes:
        actuators: ``"as_is"`` or ``"torque"``.
        lock_joints: glob patterns (``fnmatch``, case-sensitive) of joint names to remove.
        base: ``"as_is"`` or ``"fixed"`` (remove the root body's free joint).
    """

    actuators: str = "as_is"
    lock_joints: tuple[str, ...] = ()
    base: str = "as_is"
    #: a ``lock_joints`` pattern may match no joint (a note, not a problem): an estimate model's
    #: file may lack the joints the agents' file locks (a Panda without its hand)
    unmatched_ok: bool = False

    def __post_init__(self):
        if self.actuators not in ACTUATOR_MODES:
            raise ValueError(f"actuators must be one of {ACTUATOR_MODES}, got {self.actuators!r}")
        if self.base not in BASE_MODES:
            raise ValueError(f"base must be one of {BASE_MODES}, got {self.base!r}")
        object.__setattr__(self, "lock_joints", tuple(self.lock_joints))

    @property
    def edits(self) -> bool:
        """True when the file is edited beyond path resolution and joint naming."""
        return (self.actuators, self.lock_joints, self.base) != ("as_is", (), "as_is")

    def for_estimate(self) -> "Adaptation":
        """The adaptation of an ``estimate.model`` file: the agents', its lock patterns allowed to
        match nothing (the estimate's joints must still match the agents', which is checked)."""
        return dataclasses.replace(self, unmatched_ok=True)

    def resolved(self) -> dict:
        """The scenario keys that say this adaptation (for the run's JSON)."""
        return {"actuators": self.actuators, "lock_joints": list(self.lock_joints), "base": self.base}


AS_PUBLISHED = Adaptation()


@dataclasses.dataclass
class Outcome:
    """What :func:`adapt` did (``notes``) and what it could not do (``problems``): one line each."""

    notes: list = dataclasses.field(default_factory=list)
    problems: list = dataclasses.field(default_factory=list)
    renamed: set = dataclasses.field(default_factory=set)  # joints unnamed in the file, by the name given
    #: a tendon or equality couples a removed joint with a kept one (a problem): it still names the
    #: removed joint, so the compile error that follows ("joint ... not found") is only its echo
    dangling: bool = False


def adapt(spec: mujoco.MjSpec, path: Path, adaptation: Adaptation = AS_PUBLISHED) -> Outcome:
    """Edits a freshly parsed spec of ``path`` in place (see the module docstring)."""
    out = Outcome()
    _absolute_asset_paths(spec, path)
    _name_unnamed_joints(spec, out)
    _note_world_level(spec, out)
    _note_degrees(spec, out)
    if not adaptation.edits:
        return out
    keys, at = list(spec.keys), len(out.notes)
    poses = _key_poses(spec, keys)
    for k in keys:
        spec.delete(k)
    if adaptation.base == "fixed":
        _fix_base(spec, out)
    if adaptation.lock_joints:
        _lock(spec, adaptation.lock_joints, out, unmatched_ok=adaptation.unmatched_ok)
    if adaptation.actuators == "torque":
        _to_torque(spec, out)
    if keys:  # (said first, with the poses on the joints the edits left)
        out.notes.insert(at, _dropped_keys_note(keys, poses, spec))
    return out


def _key_poses(spec: mujoco.MjSpec, keys) -> list:
    """Per keyframe, {joint name: its qpos} for the slide and hinge joints, or None when the key
    sets no qpos of the file's size."""
    widths = {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4}
    where, adr = {}, 0
    for j in spec.joints:  # (qpos order: the compiled model's joint order)
        width = widths.get(j.type, 1)
        if width == 1:
            where[j.name] = adr
        adr += width
    return [{n: float(k.qpos[i]) for n, i in where.items()} if len(k.qpos) == adr else None for k in keys]


def _dropped_keys_note(keys, poses, spec: mujoco.MjSpec) -> str:
    """The note on dropped keyframes, with each one's pose on the joints the agent keeps (the
    file's named poses, such as Menagerie's 'home', are the usual start: qpos0 may lie outside a
    joint's range)."""
    names = [f"'{k.name}'" if k.name else "(unnamed)" for k in keys]
    note = (f"dropped {len(keys)} keyframe(s) {', '.join(names)}: their qpos/ctrl fit the file as published "
            "(the scenario's initial_positions set the state)")
    kept = [j.name for j in spec.joints if j.type in (mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE)]
    shown = [f"{name} = [{', '.join(f'{pose[j]:.6g}' for j in kept)}]"
             for name, pose in zip(names, poses) if pose is not None and kept]
    if shown:
        note += f"; on the agent's joints ({', '.join(kept)}): " + "; ".join(shown)
    return note


# ----------------------------------------------------------------------------- always
def _absolute_asset_paths(spec: mujoco.MjSpec, path: Path) -> None:
    """meshdir/texturedir made absolute against the file's folder: MuJoCo resolves them against
    ``modelfiledir``, which is as relative as the path the file was opened with, and the composed
    model is compiled from wherever the user runs."""
    folder = (path if isinstance(path, Path) else Path(path)).absolute().parent  # not resolve(): MuJoCo reads a
    here = str(folder)  # symlinked file's assets beside the link
    for attr in ("meshdir", "texturedir"):
        value = getattr(spec, attr)
        setattr(spec, attr, str(folder / value) if value else here)


def _note_world_level(spec: mujoco.MjSpec, out: Outcome) -> None:
    """Composition attaches the root body only: what the file puts straight under <worldbody>
    (a floor, lights, cameras, sites) stays behind. Said, since a file's floor is often there."""
    w = spec.worldbody
    parts = []
    for kind, items in (("geom", w.geoms), ("light", w.lights), ("camera", w.cameras), ("site", w.sites)):
        if items:
            names = ", ".join(f"'{x.name}'" if x.name else "(unnamed)" for x in items)
            parts.append(f"{len(items)} {kind}{'s' if len(items) > 1 else ''} ({names})")
    if parts:
        out.notes.append("not attached (outside the root body, under <worldbody>): " + "; ".join(parts)
                         + "; the scenario's world has its own floor and light")


def _note_degrees(spec: mujoco.MjSpec, out: Outcome) -> None:
    """A file that writes angles in degrees (MuJoCo's default, kept by dm_control's suite) shows
    its hinge ranges in degrees, while every figure formation_mj reads or prints is in radians:
    said, with the first limited hinge's range both ways."""
    if not spec.compiler.degree:
        return
    hinge = next((j for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_HINGE and j.range[0] < j.range[1]), None)
    if hinge is None:
        return
    deg = hinge.range
    out.notes.append(f"the file writes angles in degrees (<compiler angle=\"degree\">, MuJoCo's default): joint "
                     f"'{hinge.name}' range {_fmt_range(deg)} there is {_fmt_range(np.radians(deg), 4)} rad; "
                     "initial_positions, the references and everything info and run print are in radians")


def _name_unnamed_joints(spec: mujoco.MjSpec, out: Outcome) -> None:
    joints = spec.joints
    taken = {j.name for j in joints}
    for k, joint in enumerate(joints):
        if joint.name:
            continue
        body = joint.parent.name
        base = f"{body}_joint" if body else f"joint{k}"
        name, i = base, 1
        while name in taken:
            i += 1
            name = f"{base}{i}"
        taken.add(name)
        joint.name = name
        out.renamed.add(name)
        out.notes.append(f"the unnamed joint on body '{body or '(unnamed)'}' is called '{name}'")


# ----------------------------------------------------------------------------- base
def _roots(spec: mujoco.MjSpec) -> list:
    roots, body = [], spec.worldbody.first_body()
    while body is not None:
        roots.append(body)
        body = spec.worldbody.next_body(body)
    return roots


def _fix_base(spec: mujoco.MjSpec, out: Outcome) -> None:
    roots = _roots(spec)
    if len(roots) != 1:
        return  # reported by the one-root check
    free = [j for j in roots[0].joints if j.type == mujoco.mjtJoint.mjJNT_FREE]
    if not free:
        out.notes.append(f"base = \"fixed\": the root body '{roots[0].name}' has no free joint (its base is fixed "
                         "already)")
        return
    for j in free:
        out.notes.append(f"removed the free joint '{j.name}' of the root body '{roots[0].name}': the base is fixed "
                         "where qpos0 has it, relative to base_positions")
        _delete_joint_users(spec, {j.name}, out)
        spec.delete(j)


# ----------------------------------------------------------------------------- locking
def _lock(spec: mujoco.MjSpec, patterns, out: Outcome, *, unmatched_ok: bool = False) -> None:
    names = [j.name for j in spec.joints]
    locked = set()
    for pat in patterns:
        hit = [n for n in names if fnmatch.fnmatchcase(n, pat)]
        if not hit:
            (out.notes if unmatched_ok else out.problems).append(
                f"lock_joints pattern '{pat}' matches no joint (joints: {', '.join(names)})")
        locked.update(hit)
    if not locked:
        return
    _delete_joint_users(spec, locked, out)
    for j in list(spec.joints):
        if j.name in locked:
            spec.delete(j)
    out.notes.append(f"locked {len(locked)} joint(s) at qpos0 (removed, their bodies welded): "
                     + ", ".join(n for n in names if n in locked))


def _delete_joint_users(spec: mujoco.MjSpec, locked: set, out: Outcome) -> None:
    """Removes what involves only the ``locked`` joints; a problem for what couples them to others."""
    gone_tendons = set()
    for t in list(spec.tendons):
        joints = [w.target.name for w in t.path if w.type == mujoco.mjtWrap.mjWRAP_JOINT]
        if not joints:
            continue
        inside = [n for n in joints if n in locked]
        if len(inside) == len(joints):
            gone_tendons.add(t.name)
            spec.delete(t)
            out.notes.append(f"removed tendon '{t.name}' (only locked joints: {', '.join(joints)})")
        elif inside:
            out.dangling = True
            out.problems.append(f"tendon '{t.name}' couples locked joint(s) {', '.join(inside)} with "
                                f"{', '.join(n for n in joints if n not in locked)}: lock all of them or none")
    for eq in list(spec.equalities):
        if eq.type in _BODY_EQ:
            _delete_welded_loop(spec, eq, locked, out)
            continue
        if eq.type == mujoco.mjtEq.mjEQ_JOINT:
            objs, gone = [n for n in (eq.name1, eq.name2) if n], locked
        elif eq.type == mujoco.mjtEq.mjEQ_TENDON:
            objs, gone = [n for n in (eq.name1, eq.name2) if n], gone_tendons
        else:
            continue
        inside = [n for n in objs if n in gone]
        label = f"'{eq.name}'" if eq.name else f"between {' and '.join(objs)}"
        if len(inside) == len(objs):
            spec.delete(eq)
            out.notes.append(f"removed equality constraint {label} (only locked joints)")
        elif inside:
            out.dangling = True
            out.problems.append(f"equality constraint {label} couples locked {', '.join(inside)} with "
                                f"{', '.join(n for n in objs if n not in gone)}: lock all of them or none")
    for a in list(spec.actuators):
        target = a.target
        if (a.trntype in _JOINT_TRN and target in locked) or (a.trntype == mujoco.mjtTrn.mjTRN_TENDON
                                                            and target in gone_tendons):
            spec.delete(a)
            what = f"locked joint '{target}'" if a.trntype in _JOINT_TRN else f"tendon '{target}' (removed)"
            out.notes.append(f"removed actuator '{a.name or target}' (it drives {what})")
    remaining = {a.name for a in spec.actuators}
    for s in list(spec.sensors):
        obj = {mujoco.mjtObj.mjOBJ_JOINT: locked, mujoco.mjtObj.mjOBJ_TENDON: gone_tendons}.get(s.objtype)
        if (obj is not None and s.objname in obj) or (s.objtype == mujoco.mjtObj.mjOBJ_ACTUATOR
                                                      and s.objname not in remaining):
            spec.delete(s)
            out.notes.append(f"removed sensor '{s.name or s.objname}' (it reads '{s.objname}', removed)")


_BODY_EQ = (mujoco.mjtEq.mjEQ_CONNECT, mujoco.mjtEq.mjEQ_WELD)


def _delete_welded_loop(spec: mujoco.MjSpec, eq, locked: set, out: Outcome) -> None:
    """Removes a connect or weld constraint whose two bodies the locking welds together: every
    joint between them in the body tree is locked (a gripper's four-bar loop, say), so the
    constraint holds nothing any more. One that still spans a free joint is left to the check
    of the compiled model (it couples the agent's DOFs)."""
    between = _joints_between(spec, eq)
    if not between or not set(between) <= locked:
        return
    kind = "connect" if eq.type == mujoco.mjtEq.mjEQ_CONNECT else "weld"
    what = "sites" if eq.objtype == mujoco.mjtObj.mjOBJ_SITE else "bodies"
    ends = " and ".join(f"'{n}'" for n in (eq.name1, eq.name2 or "world"))
    spec.delete(eq)
    out.notes.append(f"removed the {kind} constraint {f'{eq.name!r} ' if eq.name else ''}between {what} {ends}: "
                     f"the joints between them are locked ({', '.join(between)}), so they are welded together")


def _joints_between(spec: mujoco.MjSpec, eq) -> list | None:
    """The names of the joints on the body-tree path between a connect/weld constraint's two
    bodies (for sites, their bodies; no second name: the world), None when a name does not
    resolve (the compiler reports it)."""
    sites = eq.objtype == mujoco.mjtObj.mjOBJ_SITE
    ends = []
    for name in (eq.name1, eq.name2):
        if not name or (name == "world" and not sites):
            ends.append(spec.worldbody)
            continue
        element = spec.site(name) if sites else spec.body(name)
        if element is None:
            return None
        ends.append(element.parent if sites else element)
    chains = [_ancestry(b) for b in ends]
    common = next(b for b in chains[0] if b in chains[1])
    return [j.name for chain in chains for body in chain[:chain.index(common)] for j in body.joints]


def _ancestry(body) -> list:
    """``body``, its parent, ..., the world body."""
    chain = []
    while body is not None:
        chain.append(body)
        body = body.parent
    return chain


# ----------------------------------------------------------------------------- torque
def is_force_motor(act) -> bool:
    """A plain force actuator: fixed gain, no bias, no activation dynamics."""
    return (act.gaintype == mujoco.mjtGain.mjGAIN_FIXED and act.dyntype == mujoco.mjtDyn.mjDYN_NONE
            and (act.biastype == mujoco.mjtBias.mjBIAS_NONE or not np.any(act.biasprm)))


def _limited(flag, rng, autolimits: bool) -> bool:
    if flag == mujoco.mjtLimited.mjLIMITED_TRUE:
        return True
    return flag == mujoco.mjtLimited.mjLIMITED_AUTO and autolimits and rng[0] < rng[1]


def _force_limit(spec: mujoco.MjSpec, act, joint) -> tuple[np.ndarray | None, str]:
    """The joint-force range of a servo turned motor, and where it comes from."""
    auto = bool(spec.compiler.autolimits)
    lo, hi, where = -np.inf, np.inf, []
    if joint is not None and _limited(joint.actfrclimited, joint.actfrcrange, auto):
        lo, hi = max(lo, joint.actfrcrange[0]), min(hi, joint.actfrcrange[1])
        where.append(f"joint {joint.name} actuatorfrcrange")
    if _limited(act.forcelimited, act.forcerange, auto):
        gear = float(act.gear[0])
        a, b = sorted((act.forcerange[0] * gear, act.forcerange[1] * gear))
        lo, hi = max(lo, a), min(hi, b)
        where.append("forcerange" + (f" x gear {gear:g}" if gear != 1 else ""))
    if not where:
        return None, "unlimited (no actuatorfrcrange or forcerange)"
    return np.array([lo, hi]), f"{_fmt_range((lo, hi))} (from {' and '.join(where)})"


def _fmt_range(r, digits: int = 6) -> str:
    return f"[{r[0]:.{digits}g}, {r[1]:.{digits}g}]"


def _kind(act) -> str:
    if act.dyntype != mujoco.mjtDyn.mjDYN_NONE:
        return "actuator with activation dynamics"
    if act.biastype != mujoco.mjtBias.mjBIAS_NONE and np.any(act.biasprm):
        b = act.biasprm
        return "position servo" if b[1] else "velocity servo" if b[2] else "biased actuator"
    return "actuator with a non-fixed gain"


def _tendon_onto_joint(spec: mujoco.MjSpec, out: Outcome) -> None:
    """An actuator on a fixed tendon that moves one joint alone (every other coefficient 0, as
    dm_control's point_mass drives root_x and root_y) drives that joint: it is moved onto it,
    its gear times the coefficient, so the joint force is what it was. A tendon with its own
    actuator force range keeps its actuator (that limit has no joint-side equal)."""
    tendons = {t.name: t for t in spec.tendons}
    auto = bool(spec.compiler.autolimits)
    for a in spec.actuators:
        tendon = tendons.get(a.target) if a.trntype == mujoco.mjtTrn.mjTRN_TENDON else None
        if tendon is None or _limited(tendon.actfrclimited, tendon.actfrcrange, auto):
            continue
        wraps = list(tendon.path)
        moving = [w for w in wraps if w.coef != 0]
        if not wraps or any(w.type != mujoco.mjtWrap.mjWRAP_JOINT for w in wraps) or len(moving) != 1:
            continue
        joint, coef = moving[0].target.name, float(moving[0].coef)
        a.trntype, a.target = mujoco.mjtTrn.mjTRN_JOINT, joint
        a.gear = np.r_[float(a.gear[0]) * coef, np.zeros(len(a.gear) - 1)]
        out.notes.append(f"actuator '{a.name or tendon.name}' on tendon '{tendon.name}', which moves joint '{joint}' "
                         f"alone (coefficient {coef:g}), -> on joint '{joint}' (gear x {coef:g}: the same joint force)")


def _to_torque(spec: mujoco.MjSpec, out: Outcome) -> None:
    _tendon_onto_joint(spec, out)
    joints = {j.name: j for j in spec.joints}
    driven = {}
    for a in list(spec.actuators):
        if a.trntype not in _JOINT_TRN or a.target not in joints:
            continue
        label = a.name or f"on {a.target}"
        if a.target in driven:
            spec.delete(a)
            out.notes.append(f"removed actuator '{label}': joint '{a.target}' is driven by '{driven[a.target]}' "
                             "already (one torque motor per joint)")
            continue
        driven[a.target] = label
        if is_force_motor(a):
            continue
        kind = _kind(a)
        limit, where = _force_limit(spec, a, joints[a.target])
        a.dyntype = mujoco.mjtDyn.mjDYN_NONE
        a.dynprm = np.r_[1.0, np.zeros(len(a.dynprm) - 1)]
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.gainprm = np.r_[1.0, np.zeros(len(a.gainprm) - 1)]
        a.biastype = mujoco.mjtBias.mjBIAS_NONE
        a.biasprm = np.zeros(len(a.biasprm))
        a.gear = np.r_[1.0, np.zeros(len(a.gear) - 1)]
        a.inheritrange = 0.0
        a.actlimited = mujoco.mjtLimited.mjLIMITED_FALSE
        a.actdim = -1
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
        a.forcerange = [0.0, 0.0]
        if limit is None:
            a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
            a.ctrlrange = [0.0, 0.0]
        else:
            a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            a.ctrlrange = limit
        out.notes.append(f"actuator '{label}' ({kind}) -> torque motor on joint '{a.target}', force range {where}")


def transmission_name(trntype) -> str:
    """What a non-joint actuator drives, in words."""
    return _TRN_NAMES.get(int(trntype), f"transmission type {int(trntype)}")
