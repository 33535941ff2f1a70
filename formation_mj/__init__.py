"""formation_mj: a MuJoCo-backed testbed for formation control of multiple dynamical systems.

Public API::

    import formation_mj
    scenario = formation_mj.load_scenario("scenarios/seed_ch6_ct.toml", overrides=["duration=20"])
    scenario = formation_mj.load_scenario("seed_ch6_ct")  # a bundled name, as on the command line
    result = formation_mj.run(scenario)
    result.e_q  # (N, n, m) the physical error q - q^d: where each agent is against where it should be
    result.e  # (N, n, m) the controller's error in decomposed coordinates
    formation_mj.metrics_of(result, scenario)  # the figures of NAME.json's "metrics"
"""

from . import _gl  # noqa: F401  (must run before the first import of mujoco)
from .errors import FormationError, ModelError, ScenarioError, ScenarioErrors

#: The public names, imported on first use (PEP 562) so that ``formation-mj list``, ``validate``
#: and ``--help`` do not load the simulation core and its compiled kernels (~2 s of imports).
_LAZY = {"Plant": "simulation.runner", "build_plant": "simulation.runner", "run": "simulation.runner",
         "Scenario": "model.scenario", "load_scenario": "model.scenario",
         "scenario_from_dict": "model.scenario", "Result": "simulation.sim", "metrics_of": "sinks.metrics"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))

__all__ = [
    "FormationError", "ModelError", "ScenarioError", "ScenarioErrors", "Plant", "Result", "Scenario", "build_plant",
    "load_scenario", "metrics_of", "run", "scenario_from_dict",
]
__version__ = "0.1.0"
