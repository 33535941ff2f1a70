"""Controller registry.

A controller is a module with

* ``NAME``: its registry key (the scenario's ``controller.kind``);
* ``KEYS``: the keys its ``[controller]`` table may hold (anything else is an unknown key);
* ``parse_params(table, n, m, check, ctx) -> params``: turns the scenario's ``[controller]``
  table into a parameter object, raising through ``check`` (a
  :class:`~formation_mj.model.scenario.Checker`) with the key path on bad input; ``ctx`` is a
  :class:`Context` with what else the scenario says that a law may need;
* ``compute(t, x, ref, model, params) -> Output``: the law, a pure function of the measured
  state ``x`` (:class:`State`), the reference sample ``ref`` ((3, n, m): position, velocity,
  acceleration of q_a^d), the estimate-model terms ``model`` (:class:`GroupModel`) and the
  parameters. It never steps MuJoCo. A law designed in decomposed coordinates returns T_a
  (``Output.Ta``); a law designed per agent returns the joint forces ``Output.T`` and the runner
  logs T_a = S^-T T.

A module may declare ``DECOMPOSED = True``: its law is designed in (q_L, q_E) and uses q_L (only
such laws accept ``[decomposition] kind = "integrated"``). A per-agent law may give
``own_error(result, params) -> (label, errors (N, k))``: the error it drives to zero, from which
the run's settling time and steady band are measured (see :mod:`formation_mj.sinks.metrics`).

A module may declare ``STATES = k`` (k > 0, or a function of its parameters returning k) and
``initial_states(params, q0) -> (k,)``: the law
has k states of its own (e.g. the path variable of a formation reference point). They are
carried as activations of zero-force integrator actuators and stepped by the plant's own
integrator (like q_L), so RK4 integrates them with the plant; the law reads them as ``x.z``
(k,) and returns their derivative as ``Output.zdot`` (k,); the run records them as
``Result.z`` (N, k). A law still never steps anything itself.

A module may define ``extra_metrics(result, params) -> dict``: the errors its own law drives
to zero (:mod:`formation_mj.sinks.metrics` adds them to the run's metrics).

A module may declare ``FORMATION = False``: its law has no formation (the scenario's
``[formation]`` table is then optional). It may give ``recorded_fields(result, params) -> {name:
(N, ny, nx)}`` (grid images the recording shows over time, with ``FIELDS`` their names) and
``recorded_points(result, params) -> {name: (k, 3)}`` (world points it draws, static).

A module may declare ``REFERENCE = False``: its law follows no [average]/[formation] trajectory
(a task law: search, pheromones); the run's summary then leaves out the errors against them.

A module may declare ``UNDERACTUATED = True``: it handles agents with fewer actuators than
DOFs (its ``Output.T`` must vanish on the DOFs without an actuator; the runner checks). Every
other controller gets fully actuated agents only.

A new controller is one module plus one entry in :data:`REGISTRY`.
"""

from __future__ import annotations

from .base import Context, GroupModel, Output, State, gain_array, state_count  # noqa: F401  (the shared types)

from . import computed_torque, sliding_mode  # noqa: E402
from . import obstacle_potentials, potentials, synchronization  # noqa: E402  (chapter 2 and 4 baselines)
from . import lawton  # noqa: E402  (chapter 2 baseline on under-actuated wheeled robots)
from . import formation_reference_point  # noqa: E402  (chapter 2 baseline: Skjetne et al.'s vessels)
from . import master_slave  # noqa: E402  (chapter 2 baseline: Rodriguez-Angeles & Nijmeijer [17])
from . import pheromones  # noqa: E402  (chapter 2 baseline: Parunak et al.'s digital pheromones)
from . import cooperative_search  # noqa: E402  (chapter 2 baseline: Vincent & Rubin's cooperative search)

REGISTRY = {
    computed_torque.NAME: computed_torque,
    sliding_mode.NAME: sliding_mode,
    synchronization.NAME: synchronization,
    potentials.NAME: potentials,
    obstacle_potentials.NAME: obstacle_potentials,
    lawton.NAME: lawton,
    formation_reference_point.NAME: formation_reference_point,
    master_slave.NAME: master_slave,
    pheromones.NAME: pheromones,
    cooperative_search.NAME: cooperative_search,
}


def get(kind: str):
    """The controller module registered as ``kind``."""
    return REGISTRY[kind]
