"""The plant of one run: the composed MuJoCo model and its layout, the data at t = 0, how the
law sees the model's terms, and the run's timing. Shapes: n agents, m DOFs each."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from ..model.builder import Layout
from ..controllers import state_count
from ..maths.decomposition import average_position, weights_phi
from ..model.terms import ModelTerms
from ..mujoco_warnings import captured


@dataclasses.dataclass(frozen=True)
class Timing:
    """dt (s); nsteps = round(duration / dt); hold: steps per law sample (0: the law runs at
    every integrator stage); log_every: steps per recorded row; rows N = nsteps / log_every + 1."""

    dt: float
    nsteps: int
    hold: int
    log_every: int

    @property
    def rows(self) -> int:
        return self.nsteps // self.log_every + 1


def timing(model: mujoco.MjModel, *, duration: float, control: str, control_period, sensing) -> Timing:
    """The run's :class:`Timing` (``log_every`` is checked apart, by :func:`check_log_every`)."""
    dt = model.opt.timestep
    hold = 0  # steps per sample; 0: continuous (the law runs at every integrator stage)
    if control == "sampled":
        hold = max(1, int(round(control_period / dt)))
    elif control != "continuous":
        raise ValueError(f"unknown control mode {control!r}")
    if sensing is not None:  # a digital controller: the law runs at every sensor sample
        hold = max(1, int(round(sensing.period / dt)))
    return Timing(dt=dt, nsteps=int(round(duration / dt)), hold=hold, log_every=1)


def check_log_every(t: Timing, log_every: int) -> Timing:
    if t.nsteps % log_every:
        raise ValueError(f"log_every ({log_every}) must divide the number of steps ({t.nsteps})")
    return dataclasses.replace(t, log_every=log_every)


def check_decomposition(decomposition: str) -> None:
    if decomposition not in ("holonomic", "integrated"):
        raise ValueError(f"unknown decomposition {decomposition!r}")


def check_states(controller, params, layout: Layout) -> int:
    """k, the law's own states, which the model must carry as integrator activations."""
    n_z = state_count(controller, params)
    if n_z != layout.z_act.size:
        raise ValueError(f"controller {controller.NAME} has {n_z} states but the model carries "
                         f"{layout.z_act.size} (build it with states={n_z})")
    return n_z


@dataclasses.dataclass
class PlantState:
    """The plant's data at t = 0 and the terms the law uses.

    data: q0, v0 (n, m) set, q_L(0) from (3.3) with the controller's inertia blocks at the
        initial state (``M0``, (n, m, m)), the law's own states z(0) (k,).
    exact: the controller's model is the plant's (no estimate was given).
    direct: the exact model of constant-inertia agents: the law reads the plant data's own
        terms (``plant_terms``) at each stage; else ``estimate`` is evaluated (the plant model
        itself when no estimate was given).
    phi_W: (n, m, m) the controller's constant weights phi_i = W_s^-1 W_i from ``M0``: the law's
        S under the holonomic decomposition of configuration-dependent agents (``holonomic``).
    M0_plant, phi_plant: the plant's own (true) inertia blocks at the initial state (n, m, m)
        and their weights, those of the position-level map q^d = S_W^-1 q_a^d of every run
        (where the agents should be does not depend on what the controller believes); the
        same arrays as ``M0`` and ``phi_W`` when the model is exact.
    constant_M: the law's inertia blocks are constant (its model's layout says so).
    warnings: MuJoCo's warnings of the forward pass at t = 0 (e.g. a full contact arena).
    """

    model: mujoco.MjModel
    layout: Layout
    data: mujoco.MjData
    direct: bool
    estimate: ModelTerms | None
    plant_terms: ModelTerms | None
    exact: bool
    M0: np.ndarray
    phi_W: np.ndarray
    M0_plant: np.ndarray
    phi_plant: np.ndarray
    holonomic: bool
    constant_M: bool
    n_z: int
    warnings: tuple = ()


def start(model: mujoco.MjModel, layout: Layout, *, q0, v0, estimate: ModelTerms | None, decomposition: str,
          controller, params, n_z: int, data: mujoco.MjData | None = None) -> PlantState:
    """The plant at t = 0 (see :class:`PlantState`), in ``data`` (reset here) or a new MjData."""
    n, m = layout.n, layout.m
    if data is None:
        d = mujoco.MjData(model)
    else:
        d = data
        mujoco.mj_resetData(model, d)
    d.qpos[layout.qpos_adr.ravel()] = np.asarray(q0, dtype=float).ravel()
    d.qvel[layout.dof_adr.ravel()] = np.asarray(v0, dtype=float).ravel()
    exact = estimate is None
    direct = exact and layout.constant_inertia
    if estimate is None and not layout.constant_inertia:
        estimate = ModelTerms(model, layout)
    plant_terms = ModelTerms(model, layout) if direct else None
    with captured() as warned:  # (collisions at t = 0 may warn: kept, not written to MUJOCO_LOG.TXT)
        mujoco.mj_fwdPosition(model, d)
        mujoco.mj_fwdVelocity(model, d)
        # (the exact model's M(q0) is in the plant's data, just computed: no second MjData for it)
        M0 = (plant_terms.read_from(d).M if direct else layout.M_blocks(d) if exact
              else estimate.evaluate(d.qpos, d.qvel).M)
        M0_plant = M0 if exact else layout.M_blocks(d)  # (the plant's M(q0), as the exact model reads it)
    d.act[layout.ql_act] = average_position(M0, d.qpos.reshape(n, m))
    phi_W = weights_phi(M0.copy())
    phi_plant = phi_W if exact else weights_phi(M0_plant.copy())
    if n_z:
        d.act[layout.z_act] = np.asarray(controller.initial_states(params, np.asarray(q0, dtype=float)), dtype=float)
    source = plant_terms or estimate
    return PlantState(model=model, layout=layout, data=d, direct=direct, estimate=estimate, plant_terms=plant_terms,
                      exact=exact, M0=M0, phi_W=phi_W, M0_plant=M0_plant, phi_plant=phi_plant,
                      holonomic=decomposition == "holonomic" and not layout.constant_inertia,
                      constant_M=source.layout.constant_inertia, n_z=n_z, warnings=tuple(warned))
