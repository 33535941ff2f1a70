"""From a validated :class:`~formation_mj.model.scenario.Scenario` to a :class:`~formation_mj.simulation.sim.Result`."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re

import mujoco
import numpy as np

from .. import controllers
from ..model.builder import Layout, World, build
from ..model.scenario import Scenario
from .sim import Result, simulate
from ..model.terms import ModelTerms
from .memory import ARRAYS_AT_PEAK, BUILD_BYTES_PER_ELEMENT, available_memory, check_memory, memory_estimate  # noqa: F401


@dataclasses.dataclass(frozen=True)
class Plant:
    """The compiled plant of a scenario: the model, its layout and the agent's info."""

    model: mujoco.MjModel
    layout: Layout
    info: object
    _spare: list = dataclasses.field(default_factory=list, repr=False, compare=False)

    @contextlib.contextmanager
    def scratch(self):
        """An MjData of the model for the block, reset afterwards and kept for the next block
        (a run, the recording's kinematics): the bindings take ~1.5 ms to make one, MuJoCo
        ~10 us to reset one. Blocks running at once (threads) each get their own."""
        d = self._spare.pop() if self._spare else mujoco.MjData(self.model)
        try:
            yield d
        finally:
            mujoco.mj_resetData(self.model, d)
            self._spare.append(d)

    def ctrl_range(self) -> np.ndarray:
        """(n, k, 2) ctrl range of each agent's actuators (agent file order), +-inf if unlimited."""
        adr = self.layout.act_adr
        rng = self.model.actuator_ctrlrange[adr].copy()
        rng[~self.model.actuator_ctrllimited[adr].astype(bool)] = (-np.inf, np.inf)
        return rng


def world_of(scenario: Scenario) -> World:
    s = scenario.sim
    return World(timestep=s.timestep, integrator=s.integrator, gravity=s.gravity, contacts=s.contacts,
                 floor=s.floor, obstacles=scenario.obstacles, fluid_density=s.fluid_density,
                 fluid_viscosity=s.fluid_viscosity, memory=s.memory)


def _underactuated(scenario: Scenario) -> bool:
    """The scenario's controller declares it handles under-actuated agents."""
    return bool(getattr(controllers.get(scenario.controller), "UNDERACTUATED", False))


def _check_scenario(scenario) -> None:
    """``scenario`` must be a validated :class:`Scenario`: a name, a path or a dict is not one
    (TypeError saying which loader makes one)."""
    if isinstance(scenario, Scenario):
        return
    got = f"expected a Scenario, got {type(scenario).__name__}"
    if isinstance(scenario, dict):
        raise TypeError(f"scenario: {got}; validate it first: formation_mj.run(formation_mj.scenario_from_dict(data))")
    if isinstance(scenario, (str, os.PathLike)):
        raise TypeError(f"scenario: {got} {str(scenario)!r}; load it first: "
                        f"formation_mj.run(formation_mj.load_scenario({str(scenario)!r}))")
    raise TypeError(f"scenario: {got}; make one with formation_mj.load_scenario(path) or "
                    f"formation_mj.scenario_from_dict(data)")


def _check_plant(plant) -> None:
    """``plant`` is None or a :class:`Plant` (TypeError naming the argument)."""
    if plant is not None and not isinstance(plant, Plant):
        raise TypeError(f"plant: expected a Plant (formation_mj.build_plant(scenario)) or None, "
                        f"got {type(plant).__name__}")


def _check_progress(progress) -> None:
    """``progress`` is None or a callable(step, nsteps), checked before anything is simulated
    (``progress=False`` was a TypeError deep in the step loop after part of the run)."""
    if progress is not None and not callable(progress):
        raise TypeError(f"progress: expected None or a callable(step, nsteps), got {type(progress).__name__} "
                        f"{progress!r}")


def build_plant(scenario: Scenario) -> Plant:
    """Composes the scenario's agents into the plant model."""
    _check_scenario(scenario)
    a = scenario.agents
    model, layout, info = build(a.model, a.count, masses=a.masses, world=world_of(scenario),
                                underactuated=_underactuated(scenario), force_limits=a.force_limits,
                                base_positions=a.base_positions, adaptation=a.adaptation,
                                states=_states(scenario))
    return Plant(model=model, layout=layout, info=info)


def _states(scenario: Scenario) -> int:
    """The number of the controller's own states (``STATES``, 0 for most laws)."""
    return controllers.state_count(controllers.get(scenario.controller), scenario.controller_params)


def build_estimate(scenario: Scenario) -> ModelTerms | None:
    """The controller's model, compiled on its own; None when the estimate is exact."""
    est = scenario.estimate
    if est.exact:
        return None
    a = scenario.agents
    path = est.model if est.model is not None else a.model
    masses = est.masses if est.masses is not None else (a.masses if est.model is None else None)
    adaptation = a.adaptation if est.model is None else a.adaptation.for_estimate()
    model, layout, _ = build(path, a.count, masses=masses, world=world_of(scenario),
                             underactuated=_underactuated(scenario), adaptation=adaptation)
    return ModelTerms(model, layout)


def run(scenario: Scenario, *, plant: Plant | None = None, progress=None, catch_interrupt: bool = False) -> Result:
    """Runs a scenario headlessly and returns its :class:`~formation_mj.simulation.sim.Result`.

    Args:
        scenario: from :func:`~formation_mj.model.scenario.load_scenario` or
            :func:`~formation_mj.model.scenario.scenario_from_dict`.
        plant: an already built plant (else built here).
        progress: optional callable(step, nsteps).
        catch_interrupt: return the completed part of the run on Ctrl-C (the CLI does).
    """
    _check_scenario(scenario)
    _check_plant(plant)
    _check_progress(progress)
    plant = plant or build_plant(scenario)
    try:
        return _simulate(scenario, plant, progress=progress, catch_interrupt=catch_interrupt)
    except mujoco.FatalError as exc:
        raise mujoco_stopped(scenario, plant.model, exc) from None


def _simulate(scenario: Scenario, plant: Plant, *, progress, catch_interrupt: bool) -> Result:
    with plant.scratch() as data:
        return simulate(
            plant.model, plant.layout, data=data,
            controller=controllers.get(scenario.controller),
            params=scenario.controller_params,
            reference=scenario.reference,
            estimate=build_estimate(scenario),
            q0=scenario.agents.initial_positions,
            v0=scenario.agents.initial_velocities,
            duration=scenario.duration,
            control=scenario.sim.control,
            control_period=scenario.sim.control_period,
            progress=progress,
            catch_interrupt=catch_interrupt,
            log_every=scenario.output.log_every,
            disturbances=scenario.disturbances,
            disturbance_belief=scenario.estimate.disturbance,
            sensing=scenario.sensing,
            seed=scenario.seed,
            decomposition=scenario.decomposition,
        )


def mujoco_stopped(scenario: Scenario, model: mujoco.MjModel, exc: Exception) -> Exception:
    """The one-line error for a MuJoCo fatal error in a run. The one a scenario can cause is
    an exhausted arena: a crowded contact scene needs more contacts and constraint rows than
    builder.arena_bytes provides for (it sizes 4 contacts per geom), and MuJoCo names what
    it requested; the error then says how large to make ``sim.memory``."""
    from ..errors import ScenarioError

    text = str(exc).strip()
    first = text.splitlines()[0] if text else type(exc).__name__
    if "out of memory" not in text and "stack overflow" not in text:
        return ScenarioError(scenario.source, None, f"MuJoCo stopped the run: {first}")
    requested = re.search(r"requested\s*=\s*([0-9]+)", text)
    need = int(model.narena) + (int(requested.group(1)) if requested else int(model.narena))
    # A power of two, at least 4 times what it had and asked for: the contacts grow in the
    # steps after the one that ran out (measured on mujoco 4.0: twice was not enough).
    suggest = 2 ** max(20, (4 * need - 1).bit_length())
    where = re.search(r"\bat (mj_[A-Za-z]+)", first)
    return ScenarioError(scenario.source, "sim.memory",
                         f"MuJoCo's arena ({_mib(model.narena)}) is too small for this run"
                         + (f" ({where.group(1)} ran out" + (f", asking for {_mib(int(requested.group(1)))} more"
                                                              if requested else "") + ")" if where else "")
                         + f": set sim.memory = \"{suggest // 2**20}M\" or more (many contacts at once need "
                           "more than the builder sizes for)")


def _mib(nbytes: int) -> str:
    return f"{nbytes / 2**20:.0f} MiB"
