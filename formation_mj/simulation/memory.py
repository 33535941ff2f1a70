"""What a run needs in memory, estimated from its scenario before anything is allocated: the
check that refuses a run that would not fit (one line, exit 2) and its hint. Light on imports
(no simulation core), so that ``formation-mj validate`` answers at once."""

from __future__ import annotations

from ..model.scenario import Scenario


#: Arrays of (rows, n, m) float64 a run holds at its peak: the recorded block (up to 10), the
#: derived arrays written to the .npz (up to 11, T_applied among them) and the recording's temporaries.
ARRAYS_AT_PEAK = 25


def available_memory() -> int:
    """Bytes this process can still allocate without swapping: MemAvailable of /proc/meminfo
    (Linux), else the physical memory (``os.sysconf``), else 16 GiB."""
    import os

    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (OSError, ValueError, AttributeError):
        return 16 * 2**30


#: Bytes the model build holds per body, joint and actuator of an agent (MjSpec elements, kept
#: alive through the merge tree until the model compiles; formation_mj.model.builder). Measured: peak
#: RSS of building 10 000 point masses (5 such elements each) 1.38 GiB above the imports, 28 KiB
#: per element; the MuJoCo arena is sized apart (builder.arena_bytes, ~100 MiB at 20 000).
BUILD_BYTES_PER_ELEMENT = 40 * 1024


def memory_estimate(scenario: Scenario) -> int:
    """Bytes a run of ``scenario`` needs: its arrays (an upper estimate, see ARRAYS_AT_PEAK)
    plus the model build (BUILD_BYTES_PER_ELEMENT)."""
    steps = int(round(scenario.duration / scenario.sim.timestep))
    rows = steps // scenario.output.log_every + 1
    info = scenario.agents.info
    elements = len(info.body_names) + info.dof + len(info.actuator_names)
    arenas = 0 if scenario.sim.memory is None else scenario.sim.memory * (1 + (not scenario.estimate.exact))
    return (8 * rows * scenario.n * scenario.m * ARRAYS_AT_PEAK + BUILD_BYTES_PER_ELEMENT * elements * scenario.n
            + arenas)


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g} GiB"


def check_memory(scenario: Scenario, available: int | None = None, *, concurrent: int = 1) -> None:
    """Refuses (ScenarioError, exit 2) a run whose arrays would not fit in memory, with a hint;
    ``concurrent`` runs of it at once (``tune --workers``) must fit together."""
    from ..errors import ScenarioError

    need = memory_estimate(scenario) * concurrent
    have = available_memory() if available is None else available
    if need > have:
        steps = int(round(scenario.duration / scenario.sim.timestep))
        runs = f"{concurrent} runs at once of {scenario.duration:g} s" if concurrent > 1 else \
            f"a run of {scenario.duration:g} s"
        raise ScenarioError(scenario.source, "duration",
                            f"{runs} with {scenario.n} agents records {steps:.3g} steps "
                            f"and needs about {_gib(need)}, more than the {_gib(have)} available; raise "
                            f"output.log_every (now {scenario.output.log_every}, a divisor of the step count), "
                            "shorten the duration" + (", use fewer --workers" if concurrent > 1 else "")
                            + (", lower sim.memory" if scenario.sim.memory is not None else "")
                            + " or use fewer agents")
