"""Model builder: n copies of one agent file composed into one MuJoCo model with MjSpec.

The agent file is parsed once; every agent attaches a deep copy of it under the prefix
``agent{i}/``, GROUP agents into a sub-spec, the sub-specs merged as a tree (see
:func:`_merge_groups`). Large models get an arena sized for what they need
(:func:`arena_bytes`) instead of MuJoCo's quadratic default. The builder also adds

* ``m`` zero-force integrator actuators ``formation/qL{k}`` whose activations carry the
  average coordinate q_L as a state stepped by the plant's own integrator (see
  :mod:`formation_mj.maths.decomposition` for why q_L needs to be a state);
* a light and a floor, visual-only unless ``World.floor`` (then it collides with the agents'
  geoms when contacts are on; wheeled agents need it);
* the scenario's obstacles as static world geoms ``obstacle{k}`` (see :mod:`formation_mj.maths.obstacles`).

:class:`Layout` holds the index arrays that map the composed model's flat vectors to
per-agent ``(n, m)`` blocks.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import warnings
from pathlib import Path

import mujoco
import numpy as np

from .agents import AgentInfo, compile_spec, inspected_agent, parse_agent, root_body
from ..errors import ModelError
from ..mujoco_warnings import captured
from ..maths.obstacles import add_to_spec as _add_obstacles
from .robots import AS_PUBLISHED, Adaptation

INTEGRATORS = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}

#: The geom group of the world's floor: hidden under MuJoCo's default visual options, and not
#: group 3, where published robot files (Menagerie, the bundled diff_drive) keep their
#: collision-only geoms, which the video must not draw for showing the floor.
FLOOR_GROUP = 5


def agent_prefix(i: int) -> str:
    """The name prefix of agent ``i`` in the composed model."""
    return f"agent{i}/"


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where each agent's quantities live in the composed model.

    Attributes:
        n, m: number of agents and DOFs per agent.
        qpos_adr, dof_adr: (n, m) indices into qpos / qvel (agent-major, so q = qpos.reshape(n, m)).
        act_adr: (n, a) the actuator index of agent i's k-th actuator (agent file order); a = m
            unless the agent is under-actuated (``n_act``).
        act_dof: (n, a) the local DOF that this actuator drives.
        ctrl_gain: (n, m) joint force per unit ctrl, per DOF.
        ql_actuators: (m,) the integrator actuators whose ctrl is qdot_L.
        ql_act: (m,) their indices into ``data.act`` (the carried q_L).
        M_index: (n, m, m) indices into ``data.M`` (MuJoCo's CSR lower triangle) of each agent's
            inertia block, symmetric; M_present marks entries inside the sparsity pattern.
        body_ids: (n, b) the bodies of each agent, geom_ids: list of arrays per agent.
        constant_inertia: every joint is a slide joint, so the M blocks never change.
        z_actuators, z_act: (k,) the integrator actuators ``formation/z{j}`` whose activations
            carry a controller's own states (``STATES`` in :mod:`formation_mj.controllers`),
            and their indices into ``data.act``; empty for laws without states.
    """

    n: int
    m: int
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    act_adr: np.ndarray
    act_dof: np.ndarray
    ctrl_gain: np.ndarray
    ql_actuators: np.ndarray
    ql_act: np.ndarray
    M_index: np.ndarray
    M_present: np.ndarray
    body_ids: np.ndarray
    geom_ids: tuple
    constant_inertia: bool
    z_actuators: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=int))
    z_act: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=int))

    @property
    def n_act(self) -> int:
        """Actuators per agent (= m when fully actuated)."""
        return self.act_adr.shape[1]

    def M_blocks(self, data: mujoco.MjData, out: np.ndarray | None = None) -> np.ndarray:
        """The per-agent inertia blocks M_i, (n, m, m), read from ``data.M``."""
        blocks = np.take(data.M, self.M_index, out=out)
        if not self.M_present.all():
            blocks[~self.M_present] = 0.0
        return blocks


@dataclasses.dataclass(frozen=True)
class World:
    """World options of the composed model."""

    timestep: float = 0.01
    integrator: str = "RK4"
    gravity: tuple = (0.0, 0.0, -9.81)
    contacts: bool = False
    floor: bool = False  # the floor plane collides (contype/conaffinity 1); needs contacts
    obstacles: tuple = ()  # formation_mj.maths.obstacles.Obstacle: static world geoms obstacle{k}
    fluid_density: float = 0.0  # kg/m^3, MuJoCo's option density (fluid forces, see README)
    fluid_viscosity: float = 0.0  # Pa s, MuJoCo's option viscosity
    memory: int | None = None  # bytes of MuJoCo's arena (<size memory>); None: arena_bytes sizes it


def build(agent_path: Path, count: int, *, masses=None, world: World = World(), underactuated: bool = False,
          force_limits=None, base_positions=None, adaptation: Adaptation = AS_PUBLISHED,
          states: int = 0):
    """Composes ``count`` copies of an agent file.

    Args:
        agent_path: the agent MJCF file.
        count: n >= 1.
        masses: optional (n,) total mass per agent (kg); body masses and inertias are scaled.
        world: timestep, integrator, gravity, contacts, floor and obstacles.
        underactuated: accept an agent with fewer actuators than DOFs (see
            :func:`~formation_mj.model.agents.inspect_agent`).
        adaptation: how each copy of the file is adapted when it is parsed (actuators to torque
            motors, locked joints, fixed base: :mod:`formation_mj.model.robots`).
        states: k >= 0 zero-force integrator actuators ``formation/z{j}`` whose activations
            carry a controller's own states, stepped by the plant's integrator like q_L.

    Returns:
        (model, layout, info): the compiled MjModel, its :class:`Layout` and the agent's
        :class:`~formation_mj.model.agents.AgentInfo`.

    Raises:
        ModelError: the agent file cannot be used.

    Within :func:`reusing_agents`, a composition built before in this process from the same
    arguments and the unchanged agent file is returned again (its model is never changed by a
    run, which simulates in its own MjData).
    """
    key = _build_key(agent_path, count, masses, world, underactuated, force_limits, base_positions, adaptation,
                     states)
    if key in _MODELS:
        return _MODELS[key]
    path = agent_path if isinstance(agent_path, Path) else Path(agent_path)
    built = _build(path, count, masses=masses, world=world, underactuated=underactuated,
                   force_limits=force_limits, base_positions=base_positions, adaptation=adaptation, states=states)
    if key is not None:
        while len(_MODELS) >= _MODELS_KEPT or (_MODELS and sum(m.nbuffer for m, _, _ in _MODELS.values())
                                               + built[0].nbuffer > _MODELS_BYTES):
            _MODELS.pop(next(iter(_MODELS)))
        _MODELS[key] = built
    return built


def _build_key(agent_path, count, masses, world, underactuated, force_limits, base_positions, adaptation, states):
    """What a build reads, as bytes (None: not reusing, or not expressible)."""
    import pickle

    if not _REUSE[0]:
        return None
    try:
        st = os.stat(agent_path)
        arrays = [None if a is None else np.asarray(a, dtype=float).tobytes() for a in (masses, force_limits,
                                                                                       base_positions)]
        return pickle.dumps((os.path.abspath(agent_path), st.st_size, st.st_mtime_ns, count, arrays,
                             [None if a is None else np.shape(a) for a in (masses, force_limits, base_positions)],
                             world, underactuated, adaptation, states))
    except Exception:  # noqa: BLE001  (anything unpicklable or unstattable: built, as without reuse)
        return None


def _build(agent_path: Path, count: int, *, masses, world: World, underactuated: bool, force_limits,
           base_positions, adaptation: Adaptation, states: int):
    """:func:`build` itself."""
    info, compiled_agent, template = _agent(agent_path, underactuated, adaptation)
    if count < 1:
        raise ValueError("count must be >= 1")
    if masses is not None:
        masses = np.asarray(masses, dtype=float)
        if masses.shape != (count,):
            raise ValueError(f"masses must have shape ({count},), got {masses.shape}")
    spec = mujoco.MjSpec()
    spec.modelname = f"formation_{agent_path.stem}_x{count}"
    spec.option.timestep = world.timestep
    spec.option.integrator = INTEGRATORS[world.integrator]
    spec.option.gravity = np.asarray(world.gravity, dtype=float)
    spec.option.density = float(world.fluid_density)
    spec.option.viscosity = float(world.fluid_viscosity)
    if not world.contacts:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
    spec.visual.map.zfar = 1e4
    spec.stat.extent = 10.0
    floor = spec.worldbody.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [0, 0, 0.05]
    floor.rgba = [0.85, 0.87, 0.9, 1]
    floor.contype = 1 if world.floor else 0
    floor.conaffinity = 1 if world.floor else 0
    floor.group = FLOOR_GROUP
    light = spec.worldbody.add_light()
    light.name = "sun"
    light.pos = [0, 0, 50]
    light.dir = [0, 0, -1]
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    light.castshadow = False
    _add_obstacles(spec, world.obstacles)

    # One parse of the file (the inspection's), attached once per agent as a deep copy
    # (copy_during_attach): every agent's elements then refer to the one parsed spec, where a
    # spec per agent makes each later attach look its compiler settings up through every
    # agent's spec (quadratic in n). The explicit inertial frames (with masses) are set on the
    # file's bodies once, per-agent masses and force limits on the attached copies.
    if template is None:  # (an agent file inspected by an earlier build: reusing_agents)
        template = parse_agent(agent_path, adaptation)
    template.option = spec.option
    root = root_body(template, agent_path)
    arena = world.memory if world.memory is not None else arena_bytes(compiled_agent, count,
                                                                       actuators=info.dof + states, world=world)
    if arena is not None:
        spec.memory = arena
    if base_positions is not None:
        base_positions = np.asarray(base_positions, dtype=float)
    if force_limits is not None:
        force_limits = np.asarray(force_limits, dtype=float)
    if masses is not None:  # (the inertial frames are every agent's: set once, on the file's bodies)
        inertials = _explicit_inertials(root, compiled_agent)
    grouped = count > GROUP  # (small groups are attached straight into the world)
    groups = []
    parent = spec
    parent.copy_during_attach = True
    for i in range(count):
        if grouped and i % GROUP == 0:
            parent = mujoco.MjSpec()
            parent.option = spec.option
            parent.copy_during_attach = True
            groups.append(parent)
        frame = parent.worldbody.add_frame()
        if base_positions is not None:  # where agent i's file is placed in the world
            frame.pos = base_positions[i]
        body = frame.attach_body(root, agent_prefix(i), "")
        if masses is not None:
            _scale_masses([body, *body.find_all(mujoco.mjtObj.mjOBJ_BODY)], inertials,
                          masses[i] / info.total_mass)
        if force_limits is not None:
            _limit_forces(parent.actuators[-info.n_act:], info, force_limits[i])
    if grouped:
        _merge_groups(spec, groups)

    first_joint = agent_prefix(0) + info.joint_names[0]
    names = [f"formation/qL{k}" for k in range(info.dof)] + [f"formation/z{j}" for j in range(states)]
    for name in names:
        act = spec.add_actuator()
        act.name = name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.target = first_joint
        act.dyntype = mujoco.mjtDyn.mjDYN_INTEGRATOR
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_NONE
        gain = np.zeros(10)
        act.gainprm = gain  # zero force: the activation is bookkeeping only
        act.ctrllimited = 0
        act.actlimited = 0
    try:
        with warnings.catch_warnings():
            for notice in _GROUP_PATTERNS:  # the groups' (see _attach_group)
                warnings.filterwarnings("ignore", message=notice)
            model = compile_spec(spec)
    except Exception as exc:
        raise ModelError(agent_path, f"the composed model does not compile: {str(exc).splitlines()[0]}") from None
    return model, _layout(model, info, count, states), info


#: Agent files checked and compiled in this process (:func:`_agent`), used while
#: :func:`reusing_agents` is on; the last few kept.
_AGENTS: dict = {}
_AGENTS_KEPT = 4
#: Compositions built in this process (:func:`build`), used while :func:`reusing_agents` is on:
#: a sweep's runs with a common random draw (one estimate for every grid point) build the same
#: estimate model again. The last 32 kept, and at most 256 MiB of models.
_MODELS: dict = {}
_MODELS_KEPT = 32
_MODELS_BYTES = 256 * 2**20
_REUSE = [False]


@contextlib.contextmanager
def reusing_agents():
    """Within it, :func:`build` takes an agent file that it inspected and compiled before in this
    process, unchanged since (its size and modification time, as a sweep's plant cache), from
    that earlier build instead of parsing, compiling and checking it again, and a composition
    of the same arguments from the earlier build of it: a sweep worker's runs build one agent
    file over and over (each run's estimate model, the same one for the grid points of a common
    random draw). tests/test_sweep_cost.py checks the runs' arrays are the same bit for bit."""
    before, _REUSE[0] = _REUSE[0], True
    try:
        yield
    finally:
        _REUSE[0] = before


def _agent(path: Path, underactuated: bool, adaptation: Adaptation):
    """(AgentInfo, the compiled agent file alone, its adapted spec uncompiled):
    :func:`inspected_agent` (which raises on an unusable file), or its earlier result
    (:func:`reusing_agents`), then with None for the spec (a spec attaches into one build only)."""
    key = None
    if _REUSE[0]:
        try:
            st = os.stat(path)
            key = (os.path.abspath(path), st.st_size, st.st_mtime_ns, underactuated, adaptation)
            hash(key)
        except (OSError, TypeError):
            key = None
        if key in _AGENTS:
            return (*_AGENTS[key], None)
    template = []
    found = inspected_agent(path, underactuated=underactuated, adaptation=adaptation, template=template)
    if key is not None:
        while len(_AGENTS) >= _AGENTS_KEPT:
            _AGENTS.pop(next(iter(_AGENTS)))
        _AGENTS[key] = found
    return (*found, template[0])


GROUP = 32
#: Groups merged into one per level of the merge tree (see _merge_groups).
FANOUT = 8
# What MuJoCo says when a group is attached, and why it does not apply: the empty prefix
# (names are unique through the agents' own prefixes), and keyframes of the agents that the
# group still holds (they are namespaced agent{i}/KEY all the same: tests compare the models).
_GROUP_NOTICES = ("Attaching a spec with an empty prefix", "Child model has pending keyframes")
_GROUP_PATTERNS = tuple(re.escape(notice) for notice in _GROUP_NOTICES)


def _merge_groups(spec: mujoco.MjSpec, groups: list) -> None:
    """Attaches the groups (agent order) into ``spec``, merged as a tree.

    Every attach re-indexes the names of everything the parent holds, so it costs time in
    proportion to the parent's size: attaching n/GROUP groups one after another into one spec
    is quadratic in n. Merged FANOUT at a time, level by level, each level costs about O(n)
    and there are log(n / GROUP) levels. MuJoCo keeps every attached spec alive inside its parent
    until the model is built, so each level is one more copy in memory: FANOUT = 8 gives three
    levels at 10 000 agents and attaches as fast as 2 or 4 (measured). Each group is attached after its predecessors at the same world-origin frame
    depth, so bodies, DOFs and actuators keep agent order: the compiled model is the one of
    attaching every agent straight into the world, bit for bit (tests/test_structure.py)."""
    level = list(groups)
    groups.clear()  # (merged groups are held by their parents from here on)
    while len(level) > 1:
        merged = []
        for j in range(0, len(level), FANOUT):
            parent = level[j]
            for child in level[j + 1:j + FANOUT]:
                _attach_group(parent, child)
            merged.append(parent)
        level = merged
    _attach_group(spec, level[0])


#: Above this, MuJoCo's own arena size (``memory = -1``) is replaced by :func:`arena_bytes`'s.
ARENA_DEFAULT_LIMIT = 2**30
#: Arena room per DOF for mj_step's stack (mjtNums). Measured (``d.maxuse_arena`` after 20
#: steps, 300 agents of point_mass and planar_body, RK4 / implicit / implicitfast / Euler,
#: contacts off and on): at most 96 mjtNums per DOF, so 256 leaves a margin of 2.6x.
STACK_PER_DOF = 256
#: Contacts per geom the arena leaves room for when contacts are on (an agent on the floor
#: touching a few neighbours), and constraint rows per contact (condim 6, pyramidal: 10).
CONTACTS_PER_GEOM = 4
ROWS_PER_CONTACT = 10


def _counts(agent: mujoco.MjModel, count: int, actuators: int, world: World) -> dict:
    """The sizes of the composed model, from one compiled agent (before composing)."""
    c = {k: count * int(getattr(agent, k)) for k in
         ("nq", "nv", "nu", "na", "njnt", "ngeom", "nsite", "neq", "ntendon", "nwrap")}
    c["nbody"] = count * (agent.nbody - 1) + 1
    c["nu"] += actuators  # formation/qL{k} and formation/z{j}
    c["na"] += actuators
    c["ngeom"] += 1 + len(world.obstacles)  # the floor
    return c


def mujoco_default_arena(c: dict) -> int:
    """The arena MuJoCo sizes for a model without ``memory`` (user_model.cc, mujoco 4.1:
    njmax = 500, nconmax = 100 when unset), from the model's sizes ``c``. Its dense term,
    5 (njmax + neq + nv)^2 mjtNums, is 16.8 GB at 10 000 point masses and 65 GB at 20 000:
    every MjData allocates it (mj_makeData, compiling included), which is why 20 000 point
    masses failed with "Could not allocate memory"."""
    njmax, nconmax = 500, 100
    rows = njmax + c["neq"] + c["nv"]
    linear = sum(c[k] for k in ("nq", "nv", "nu", "na", "nbody", "njnt", "ngeom", "nsite", "neq",
                                "ntendon", "nwrap"))
    nbytes = 8 * max(1000, 5 * rows * rows + 20 * linear)
    nbytes += (nconmax * _CONTACT_BYTES
               + njmax * (8 * 4 + 14 * 8) + c["nv"] * 3 * 4 + njmax * c["nv"] * (2 * 4 + 2 * 8)
               + njmax * njmax * (4 + 8))
    return _round_mib(nbytes)


def arena_bytes(agent: mujoco.MjModel, count: int, *, actuators: int, world: World) -> int | None:
    """MuJoCo's arena (``spec.memory``, MJCF ``<size memory>``) for ``count`` copies of the
    compiled ``agent``; None (MuJoCo's own size) unless MuJoCo's would exceed
    ARENA_DEFAULT_LIMIT.

    A composed model's DOFs are agent blocks with sparse coupling (MuJoCo's sparse Jacobian
    above 60 DOFs), so what a step needs grows linearly: MuJoCo's linear term (20 mjtNums per
    element), STACK_PER_DOF per DOF and, with contacts on, CONTACTS_PER_GEOM contacts per geom
    with ROWS_PER_CONTACT constraint rows of sparse Jacobian rows (two agents' DOFs each)."""
    c = _counts(agent, count, actuators, world)
    if mujoco_default_arena(c) <= ARENA_DEFAULT_LIMIT:
        return None
    linear = sum(c[k] for k in ("nq", "nv", "nu", "na", "nbody", "njnt", "ngeom", "nsite", "neq",
                                "ntendon", "nwrap"))
    nbytes = 8 * (1000 + 20 * linear + STACK_PER_DOF * c["nv"])
    if world.contacts:
        row = 8 * (40 + 2 * 2 * int(agent.nv))  # per-row arrays + J and its transpose (value, index)
        nbytes += c["ngeom"] * CONTACTS_PER_GEOM * (_CONTACT_BYTES + ROWS_PER_CONTACT * row)
    return _round_mib(nbytes)


#: sizeof(mjContact) in mujoco 4.1 is 552 bytes; 1 KiB stays an upper bound if it grows.
_CONTACT_BYTES = 1024


def _round_mib(nbytes: int) -> int:
    mib = 2**20
    return -(-int(nbytes) // mib) * mib


def _attach_group(spec: mujoco.MjSpec, group: mujoco.MjSpec) -> None:
    """Attaches a group of already prefixed agents at the world origin with no prefix of its
    own. MuJoCo warns that an empty prefix "may prevent the model from being saved" (as XML,
    which formation_mj never does; the names are unique through the agents' prefixes) and,
    for agent files with keyframes, that they "will not be namespaced correctly" (they are:
    agent{i}/KEY, as when attached directly): those messages are dropped, any other is passed
    on as a Python warning."""
    with captured() as messages:
        spec.attach(group, frame=spec.worldbody.add_frame(), prefix="")
    for msg in messages:
        if not any(notice in msg for notice in _GROUP_NOTICES):
            warnings.warn(msg.strip(), stacklevel=3)


def _limit_forces(actuators: list, info: AgentInfo, limits: np.ndarray) -> None:
    """Actuator ctrlrange (one agent's actuators, file order) such that the joint force of each
    DOF stays within +-limits (m,), and within the file's own ctrlrange where that is tighter (a
    published robot's torque limits, e.g. the Panda's 12 N m on joints 5-7, are never raised)."""
    for k, act in enumerate(actuators):
        dof = info.act_dof[k]
        bound = float(limits[dof]) / abs(float(info.ctrl_gain[dof]))
        own = info.ctrlrange[k] if info.ctrlrange is not None else (-np.inf, np.inf)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [max(-bound, float(own[0])), min(bound, float(own[1]))]


def _explicit_inertials(root: mujoco.MjsBody, compiled: mujoco.MjModel) -> tuple:
    """Makes the inertials of the agent file's bodies (``root`` and its descendants, in the
    order of the compiled agent's bodies) explicit, at the compiled frames (every attached copy
    has them); returns the compiled (b,) masses and (b, 3) diagonal inertias, which
    :func:`_scale_masses` scales per agent."""
    bodies = [root, *root.find_all(mujoco.mjtObj.mjOBJ_BODY)]
    if len(bodies) != compiled.nbody - 1:
        raise ModelError(None, "internal: body count mismatch while scaling masses")
    ipos, iquat = compiled.body_ipos, compiled.body_iquat
    for b, bid in zip(bodies, range(1, compiled.nbody)):
        b.explicitinertial = True
        b.ipos = ipos[bid]
        b.iquat = iquat[bid]
        b.fullinertia = [np.nan, 0, 0, 0, 0, 0]
    return compiled.body_mass[1:].copy(), compiled.body_inertia[1:].copy()


def _scale_masses(bodies: list, inertials: tuple, factor: float) -> None:
    """Sets one agent's body masses and inertias (root first, in the order of the compiled
    agent's bodies): :func:`_explicit_inertials`' ones times ``factor``."""
    masses, inertias = inertials
    if len(bodies) != len(masses):
        raise ModelError(None, "internal: body count mismatch while scaling masses")
    for b, mass, inertia in zip(bodies, masses, inertias):
        b.mass = mass * factor
        b.inertia = inertia * factor


def _layout(model: mujoco.MjModel, info: AgentInfo, n: int, states: int = 0) -> Layout:
    """The index arrays, from the model's arrays (one name lookup per joint; everything else
    vectorised over the agents, so that it stays O(n) at n = 20 000)."""
    m = info.dof
    na = info.n_act
    jid = _ids(model, mujoco.mjtObj.mjOBJ_JOINT, [agent_prefix(i) + jn for i in range(n) for jn in info.joint_names]
               ).reshape(n, m)
    qpos_adr = model.jnt_qposadr[jid].astype(int)
    dof_adr = model.jnt_dofadr[jid].astype(int)
    flat = np.arange(n * m)
    if not ((qpos_adr.ravel() == flat).all() and (dof_adr.ravel() == flat).all()):
        raise ModelError(info.path, "internal: agent DOFs are not contiguous")
    body_ids, geom_ids = _agent_elements(model, model.body_rootid[model.jnt_bodyid[jid[:, 0]]], info)
    act_adr = np.arange(n * na, dtype=int).reshape(n, na)
    act_dofs = model.jnt_dofadr[model.actuator_trnid[act_adr, 0]].astype(int)
    local = act_dofs - dof_adr[:, :1]
    if local.min(initial=0) < 0 or local.max(initial=0) >= m:
        raise ModelError(info.path, "internal: actuator order does not follow agent order")
    act_dof = local
    ctrl_gain = np.zeros((n, m))
    ctrl_gain[np.arange(n)[:, None], act_dof] = model.actuator_gainprm[act_adr, 0] * model.actuator_gear[act_adr, 0]
    ql_actuators = _ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR, [f"formation/qL{k}" for k in range(m)])
    ql_act = model.actuator_actadr[ql_actuators].astype(int)
    z_actuators = (_ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR, [f"formation/z{j}" for j in range(states)]) if states
                   else np.zeros(0, dtype=int))
    z_act = model.actuator_actadr[z_actuators].astype(int)
    M_index, M_present = _m_index(model, dof_adr)
    return Layout(
        n=n, m=m, qpos_adr=qpos_adr, dof_adr=dof_adr, act_adr=act_adr, act_dof=act_dof,
        ctrl_gain=ctrl_gain, ql_actuators=ql_actuators, ql_act=ql_act, M_index=M_index,
        M_present=M_present, body_ids=body_ids, geom_ids=geom_ids,
        constant_inertia=info.constant_inertia, z_actuators=z_actuators, z_act=z_act,
    )


def _ids(model: mujoco.MjModel, kind, names: list) -> np.ndarray:
    """(len(names),) the ids of the named elements of one kind (``mj_name2id``: half the cost of
    ``model.joint(name)``, which builds a view of the element)."""
    ids = [mujoco.mj_name2id(model, kind, name) for name in names]
    if min(ids, default=0) < 0:
        raise ModelError(None, f"internal: the composed model has no '{names[ids.index(min(ids))]}'")
    return np.array(ids, dtype=int)


def _agent_elements(model: mujoco.MjModel, roots: np.ndarray, info: AgentInfo):
    """((n, b) body ids, per-agent geom id arrays) of the agents whose root bodies are
    ``roots`` (n,), each in id order. (A stable sort by owner puts the -1 of the elements that
    are nobody's first, then each agent's in id order; the counts shifted by one count them.)"""
    n = roots.size
    agent_of = np.full(model.nbody, -1, dtype=int)
    agent_of[roots] = np.arange(n)  # (root > 0: the world body is nobody's)
    body_owner = agent_of[model.body_rootid]
    counts = np.bincount(body_owner + 1, minlength=n + 1)
    per_agent = counts[1:]
    if not (per_agent == per_agent[0]).all():
        raise ModelError(info.path, "internal: agents with different body counts")
    bodies = np.argsort(body_owner, kind="stable")[counts[0]:]
    geom_owner = body_owner[model.geom_bodyid]
    counts = np.bincount(geom_owner + 1, minlength=n + 1)
    ends = np.cumsum(counts[1:]).tolist()
    geoms = np.argsort(geom_owner, kind="stable")[counts[0]:].astype(int)
    return bodies.reshape(n, per_agent[0]).astype(int), tuple(geoms[a:b] for a, b in zip([0] + ends[:-1], ends))


def _m_index(model: mujoco.MjModel, dof_adr: np.ndarray):
    """(n, m, m) indices into ``data.M`` (CSR lower triangle) of each agent's inertia block and
    (n, m, m) whether the entry is inside the sparsity pattern."""
    # Every (agent, a, b) entry at once: row r = max and column c = min of the two DOFs, found
    # among the (at most ``width``) stored columns of row r.
    width = int(model.M_rownnz.max(initial=0))
    offsets = np.arange(width)
    r = np.maximum(dof_adr[:, :, None], dof_adr[:, None, :])
    c = np.minimum(dof_adr[:, :, None], dof_adr[:, None, :])
    start = model.M_rowadr[r].astype(int)
    inside = offsets < model.M_rownnz[r][..., None]
    cols = model.M_colind[np.minimum(start[..., None] + offsets, model.M_colind.size - 1)]
    hit = (cols == c[..., None]) & inside
    M_present = hit.any(axis=-1)
    M_index = np.where(M_present, start + hit.argmax(axis=-1), 0)
    return M_index, M_present
