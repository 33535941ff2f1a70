"""Disturbance forces: the F_i of (3.1), as joint forces applied through ``qfrc_applied``.

Each ``[[disturbances]]`` entry acts on some agents (default: all) and is one of

* ``constant``: ``force`` (m,) N (N·m for hinges);
* ``sinusoid``: ``amplitude`` (m,), ``omega`` rad/s (m,), ``phase`` rad (m,);
* ``random``: seeded band-limited noise with standard deviation ``sigma`` (m,) and ``bandwidth``
  Hz: a sum of 32 sinusoids with frequencies drawn uniformly in (0, bandwidth] and random
  phases, per agent and DOF, scaled so that its standard deviation is ``sigma``. It is a closed
  form in t, so every integrator stage gets the value at its own time and runs are
  bit-identical for the same seed;
* ``kick``: an impulse ``impulse`` (m,) N·s delivered as a raised-cosine force pulse
  (J / D)(1 - cos(2 pi (t - time) / D)) over [``time``, ``time`` + D], D = ``duration``
  (default 10 timesteps). The pulse is smooth, so RK4 delivers the impulse to integrator
  accuracy; a rectangular one-step pulse would not (its end stage falls on the next step's
  boundary and RK4 would apply 5/6 of it).

and is active on [``start``, ``end``). Randomness comes from the scenario's ``seed`` through a
``numpy.random.SeedSequence`` per entry, never from global state.

What the controller believes is ``estimate.disturbance``: ``"unknown"`` (F^ = 0, the default),
``"known"`` (F^ = F) or a number c (F^ = c F, a wrong estimate).
"""

from __future__ import annotations

import dataclasses

import numpy as np

KINDS = ("constant", "sinusoid", "random", "kick")
KEYS = {"kind", "agents", "start", "end", "force", "amplitude", "omega", "phase", "sigma", "bandwidth", "impulse",
        "time", "duration"}
N_TONES = 32


@dataclasses.dataclass(frozen=True)
class Disturbance:
    """One validated entry; arrays per DOF (m,), ``agents`` the agent indices it acts on."""

    kind: str
    agents: tuple
    start: float = 0.0
    end: float = np.inf
    force: np.ndarray | None = None
    amplitude: np.ndarray | None = None
    omega: np.ndarray | None = None
    phase: np.ndarray | None = None
    sigma: np.ndarray | None = None
    bandwidth: float = 1.0
    impulse: np.ndarray | None = None
    time: float = 0.0
    duration: float = 0.0
    tones: tuple = ()  # random: (freq (k, m, K), phase (k, m, K), scale (k, m)) per acted agent

    def resolved(self) -> dict:
        out = {"kind": self.kind, "agents": list(self.agents), "start": self.start,
               "end": None if np.isinf(self.end) else self.end}
        for k in ("force", "amplitude", "omega", "phase", "sigma", "impulse"):
            v = getattr(self, k)
            if v is not None:
                out[k] = np.asarray(v).tolist()
        if self.kind == "random":
            out["bandwidth"] = self.bandwidth
        if self.kind == "kick":
            out["time"], out["duration"] = self.time, self.duration
        return out


def with_tones(d: Disturbance, seed_seq: np.random.SeedSequence, m: int) -> Disturbance:
    """A ``random`` entry with its seeded tones drawn."""
    rng = np.random.default_rng(seed_seq)
    k = len(d.agents)
    freq = rng.uniform(0.0, 1.0, size=(k, m, N_TONES)) * d.bandwidth * 2 * np.pi
    freq = np.where(freq == 0.0, d.bandwidth * np.pi, freq)
    phase = rng.uniform(0.0, 2 * np.pi, size=(k, m, N_TONES))
    scale = np.asarray(d.sigma, dtype=float) * np.sqrt(2.0 / N_TONES) * np.ones((k, m))
    return dataclasses.replace(d, tones=(freq, phase, scale))


class Disturbances:
    """All entries of a scenario: ``sample(times)`` -> (len(times), n, m) joint forces."""

    def __init__(self, entries, n: int, m: int):
        self.entries = tuple(entries)
        self.n, self.m = n, m

    def __bool__(self) -> bool:
        return bool(self.entries)

    def sample(self, times: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        t = np.asarray(times, dtype=float)
        if out is None:
            out = np.zeros((len(t), self.n, self.m))
        else:
            out[...] = 0.0
        for d in self.entries:
            on = (t >= d.start) & (t < d.end)
            if d.kind == "kick":
                on &= (t >= d.time) & (t <= d.time + d.duration)
            if not on.any():
                continue
            idx = list(d.agents)
            tt = t[on]
            if d.kind == "constant":
                f = np.broadcast_to(d.force, (len(tt), len(idx), self.m))
            elif d.kind == "sinusoid":
                f = np.broadcast_to((d.amplitude * np.sin(d.omega * tt[:, None] + d.phase))[:, None, :],
                                    (len(tt), len(idx), self.m))
            elif d.kind == "kick":
                shape = (1.0 - np.cos(2 * np.pi * (tt - d.time) / d.duration)) / d.duration
                f = np.broadcast_to((shape[:, None] * d.impulse)[:, None, :], (len(tt), len(idx), self.m))
            else:
                freq, phase, scale = d.tones
                f = scale * np.sin(freq[None] * tt[:, None, None, None] + phase[None]).sum(axis=-1)
            sub = out[on]
            sub[:, idx] += f
            out[on] = sub
        return out

    def kicks(self) -> list:
        """(time, agents) of every kick, for the rejection metrics."""
        return [(d.time, d.agents) for d in self.entries if d.kind == "kick"]

    def active_mask(self, times: np.ndarray) -> np.ndarray:
        """True where any non-kick entry acts."""
        t = np.asarray(times, dtype=float)
        mask = np.zeros(len(t), dtype=bool)
        for d in self.entries:
            if d.kind != "kick":
                mask |= (t >= d.start) & (t < d.end)
        return mask


def parse(data: dict, source, checker_cls, n: int, m: int, timestep: float, seed: int) -> Disturbances:
    """The ``[[disturbances]]`` array, validated (key paths like ``disturbances[1].sigma``)."""
    raw = data.get("disturbances", [])
    if not isinstance(raw, list) or not all(isinstance(x, dict) for x in raw):
        checker_cls(source).fail("disturbances", "expected an array of tables ([[disturbances]])")
    seeds = np.random.SeedSequence([seed, 0x46D15]).spawn(max(len(raw), 1))
    out = []
    for k, tab in enumerate(raw):
        c = checker_cls(source, f"disturbances[{k}]")
        c.unknown(tab, KEYS)
        kind = c.choice(tab, "kind", KINDS, required=True)
        agents = tab.get("agents", list(range(n)))
        if (not isinstance(agents, list) or not agents
                or not all(isinstance(a, int) and not isinstance(a, bool) for a in agents)):
            c.fail("agents", "expected a non-empty list of agent indices (0-based)")
        bad = [a for a in agents if not 0 <= a < n]
        if bad:
            c.fail("agents", f"index {bad[0]} is out of range (agents 0..{n - 1})")
        if len(set(agents)) != len(agents):
            c.fail("agents", "lists an agent twice")
        start = c.number(tab, "start", default=0.0, nonneg=True)
        end = c.number(tab, "end", default=np.inf)
        if end <= start:
            c.fail("end", f"{end:g} must be after start ({start:g})")
        allowed = {"constant": {"force"}, "sinusoid": {"amplitude", "omega", "phase"},
                   "random": {"sigma", "bandwidth"}, "kick": {"impulse", "time", "duration"}}[kind]
        for key in sorted(KEYS - {"kind", "agents", "start", "end"} - allowed):
            if key in tab:
                c.fail(key, f"does not apply to kind = \"{kind}\"")
        per_dof = dict(what=f"one per DOF ({m})", by_agents=True)  # (a misfit is collected)
        d = Disturbance(kind=kind, agents=tuple(agents), start=start, end=end)
        if kind == "constant":
            d = dataclasses.replace(d, force=c.array(tab, "force", (m,), required=True, **per_dof))
        elif kind == "sinusoid":
            d = dataclasses.replace(
                d, amplitude=c.array(tab, "amplitude", (m,), required=True, **per_dof),
                omega=c.array(tab, "omega", (m,), required=True, **per_dof),
                phase=c.array(tab, "phase", (m,), default=np.zeros(m), **per_dof))
        elif kind == "random":
            d = dataclasses.replace(d, sigma=c.array(tab, "sigma", (m,), required=True, nonneg=True, **per_dof),
                                    bandwidth=c.positive(tab, "bandwidth", default=1.0))
            if d.bandwidth > 0.5 / timestep:
                c.fail("bandwidth", f"{d.bandwidth:g} Hz is above the Nyquist frequency of sim.timestep "
                                    f"({0.5 / timestep:g} Hz)")
            d = with_tones(d, seeds[k], m)
        else:
            time = c.number(tab, "time", required=True, nonneg=True)
            duration = c.positive(tab, "duration", default=10 * timestep)
            d = dataclasses.replace(d, impulse=c.array(tab, "impulse", (m,), required=True, **per_dof),
                                    time=time, duration=duration)
        out.append(d)
    return Disturbances(out, n, m)


def parse_belief(value, checker) -> float:
    """``estimate.disturbance``: the factor c in F^ = c F ("unknown" 0, "known" 1)."""
    if value is None or value == "unknown":
        return 0.0
    if value == "known":
        return 1.0
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        checker.fail("disturbance", f"expected \"known\", \"unknown\" or a number (F^ = c F), got {value!r}")
    return float(value)
