"""Sensing and velocity estimation: what a controller without full-state feedback sees.

With a ``[sensing]`` section the controller no longer gets the plant's state. Every sensor
period T_s (a whole multiple of the timestep) the sensor returns the joint positions

    y_k = quantise(q(t_k - delay) + v_k),   v_k ~ N(0, diag(position_noise^2)),

(seeded from the scenario's ``seed``), an estimator turns them into (q^, qdot^), and the law
runs on those with the estimate model evaluated at them; its output is held until the next
sample (a digital controller). The recorded ``qa``, ``e`` and ``s`` stay the true ones, so the
closed-loop error compares directly with full-state feedback; ``q_hat`` and ``qvel_hat``
record the estimates.

Estimators (vectorised over agents and DOFs):

* ``exact``: an ideal sensor, the true positions and velocities at the sensor rate (no noise,
  quantisation or delay allowed): sampled full-state feedback, the baseline to compare with;
* ``differentiation``: q^ = y, qdot^ a first-order low-pass (cut-off ``cutoff`` Hz) of the
  backward difference (y_k - y_{k-1}) / T_s;
* ``kalman``: a Kalman filter per agent and DOF on the double integrator q'' = a driven by the
  acceleration the controller commanded, a = M^^-1 (T - h^) from its estimate model, with white
  acceleration noise ``process_noise`` (m/s^2) and measurement noise position_noise^2 +
  resolution^2 / 12. A two-state filter is a few lines of numpy, vectorised over all agents;
  no library fits better.

The controller forms its average coordinate from the estimates with (3.3), exact for constant
inertia (the bundled point masses); for configuration-dependent agents it is the position-level
average (documented approximation).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

KEYS = {"rate", "position_noise", "quantization", "delay", "velocity", "cutoff", "process_noise"}
ESTIMATORS = ("differentiation", "kalman", "exact")
#: The keys that do not apply to each velocity estimator (an error when given).
UNUSED = {"kalman": ("cutoff",), "differentiation": ("process_noise",),
          "exact": ("cutoff", "process_noise", "position_noise", "quantization", "delay")}


@dataclasses.dataclass(frozen=True)
class SensingConfig:
    """Validated ``[sensing]``: period (s), noise / resolution (m,), delay in samples."""

    period: float
    noise: np.ndarray
    resolution: np.ndarray
    delay_samples: int
    velocity: str
    cutoff: float
    process_noise: float

    def resolved(self) -> dict:
        """The ``[sensing]`` keys of this configuration: those its velocity estimator uses (the
        others are errors in a scenario: the run's JSON must load back)."""
        out = {"rate": 1.0 / self.period, "position_noise": self.noise.tolist(),
               "quantization": self.resolution.tolist(), "delay": self.delay_samples * self.period,
               "velocity": self.velocity, "cutoff": self.cutoff, "process_noise": self.process_noise}
        return {k: v for k, v in out.items() if k not in UNUSED[self.velocity]}


def parse(data: dict, checker, m: int, timestep: float, duration: float = math.inf) -> SensingConfig | None:
    """The ``[sensing]`` table (None when absent)."""
    if "sensing" not in data:
        return None
    t = checker.table(data, "sensing")
    c = checker.sub("sensing")
    c.unknown(t, KEYS)
    rate = c.positive(t, "rate", default=1.0 / timestep)
    period = 1.0 / rate
    if not math.isfinite(period) or period > duration:
        c.fail("rate", f"{rate:g} Hz: one sample every {period:g} s is longer than the run ({duration:g} s)")
    ratio = period / timestep
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        c.fail("rate", f"{rate:g} Hz: its period must be a whole multiple of sim.timestep ({timestep:g} s)")
    period = round(ratio) * timestep
    noise = c.array(t, "position_noise", (m,), default=np.zeros(m), nonneg=True, what=f"one per DOF ({m})",
                    by_agents=True)
    resolution = c.array(t, "quantization", (m,), default=np.zeros(m), nonneg=True, what=f"one per DOF ({m})",
                         by_agents=True)
    delay = c.number(t, "delay", default=0.0, nonneg=True)
    if delay >= duration:
        c.fail("delay", f"{delay:g} s is not shorter than the run ({duration:g} s)")
    d_ratio = delay / period
    if abs(d_ratio - round(d_ratio)) > 1e-9 * max(1.0, d_ratio):
        c.fail("delay", f"{delay:g} s is not a whole multiple of the sensor period ({period:g} s)")
    velocity = c.choice(t, "velocity", ESTIMATORS, default="differentiation")
    cutoff = c.positive(t, "cutoff", default=0.2 * rate)
    if cutoff >= 0.5 * rate:
        c.fail("cutoff", f"{cutoff:g} Hz must be below half the sensor rate ({0.5 * rate:g} Hz)")
    process_noise = c.positive(t, "process_noise", default=1.0)
    for k in UNUSED[velocity]:
        if k in t:
            c.fail(k, f"does not apply to velocity = \"{velocity}\"")
    return SensingConfig(period=period, noise=noise, resolution=resolution, delay_samples=int(round(d_ratio)),
                         velocity=velocity, cutoff=cutoff, process_noise=process_noise)


class Sensor:
    """Noisy, quantised, delayed position samples; ``rng`` is passed in (no global state)."""

    def __init__(self, cfg: SensingConfig, n: int, m: int, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.history = []  # true positions of the last delay + 1 samples

    def measure(self, q_true: np.ndarray) -> np.ndarray:
        self.history.append(np.array(q_true, dtype=float))
        if len(self.history) > self.cfg.delay_samples + 1:
            self.history.pop(0)
        y = self.history[0] + self.rng.standard_normal(q_true.shape) * self.cfg.noise
        res = self.cfg.resolution
        return np.where(res > 0, np.round(y / np.where(res > 0, res, 1.0)) * res, y)


class Differentiator:
    """q^ = y; qdot^ = low-pass of the backward difference."""

    def __init__(self, cfg: SensingConfig, q0: np.ndarray):
        self.Ts = cfg.period
        self.alpha = 1.0 - np.exp(-2 * np.pi * cfg.cutoff * self.Ts)
        self.y = None
        self.v = np.zeros_like(q0, dtype=float)

    def update(self, y: np.ndarray, accel=None):
        if self.y is not None:
            self.v += self.alpha * ((y - self.y) / self.Ts - self.v)
        self.y = y.copy()
        return self.y, self.v


class Kalman:
    """Per agent and DOF: x = (q, qdot), x+ = F x + B a, y = q + noise."""

    def __init__(self, cfg: SensingConfig, q0: np.ndarray):
        Ts = self.Ts = cfg.period
        self.F = np.array([[1.0, Ts], [0.0, 1.0]])
        self.B = np.array([0.5 * Ts * Ts, Ts])
        q_ = cfg.process_noise ** 2
        self.Q = q_ * np.array([[Ts ** 4 / 4, Ts ** 3 / 2], [Ts ** 3 / 2, Ts ** 2]])
        self.R = np.broadcast_to(cfg.noise ** 2 + cfg.resolution ** 2 / 12.0, q0.shape) + 1e-18
        self.x = None
        self.P = np.broadcast_to(np.diag([self.R.max() + 1e-12, 1.0]), q0.shape + (2, 2)).copy()

    def update(self, y: np.ndarray, accel=None):
        if self.x is None:
            self.x = np.stack([y, np.zeros_like(y)], axis=-1)
        else:
            a = np.zeros_like(y) if accel is None else accel
            self.x = self.x @ self.F.T + a[..., None] * self.B
            self.P = self.F @ self.P @ self.F.T + self.Q
        S = self.P[..., 0, 0] + self.R
        K = self.P[..., :, 0] / S[..., None]
        innov = y - self.x[..., 0]
        self.x = self.x + K * innov[..., None]
        self.P = self.P - K[..., :, None] * self.P[..., 0, None, :]
        return self.x[..., 0].copy(), self.x[..., 1].copy()


def estimator(cfg: SensingConfig, q0: np.ndarray):
    return {"kalman": Kalman, "differentiation": Differentiator}[cfg.velocity](cfg, q0)
