"""Reference and disturbance sources: q_a^d (3, n, m) and F (n, m) sampled ahead in chunks of
steps at the times MuJoCo's integrator stages will have, and the disturbance applied at every stage."""

from __future__ import annotations

import numpy as np

from ._reference_kernels import TableFill


class ReferenceTable:
    """q_a^d sampled ahead, a chunk of steps at a time, at the times MuJoCo's stages will have.

    MuJoCo advances ``time`` by repeated addition of the timestep and evaluates RK4's stages at
    ``time + c h`` (c = 0, 1/2, 1); the table holds the step-start times and the half-steps and
    is looked up by step index, with an exact float comparison. Any other time (another
    integrator's stages) is evaluated directly, so the result never depends on the table.

    A chunk is at most 4096 steps (no more than the run needs, rounded up to a power of two)
    and its samples (step starts and half steps) at most :data:`TABLE_BYTES`: a small group
    samples many steps per call (the call's fixed cost is most of it), a large group a few
    steps at a time, so the table stays in cache and is not fresh memory for every run.
    """

    TABLE_BYTES = 4 << 20
    KEPT_BYTES = 4 << 20

    def __init__(self, reference, dt: float, nsteps: int, shape: tuple, chunk: int | None = None):
        self.reference = reference
        # ``sample(times, out)``: compiled for a polynomial or any average with a formation
        # (the same values as ``reference.sample``, bit for bit), else the reference's own.
        fill = TableFill.of(reference)
        self.sample = fill if fill is not None else (lambda times, out: reference.sample(times, out=out))
        self.kept, self.keep_every = None, 0
        self.dt = dt
        if chunk is None:
            per_step = 2 * 8 * int(np.prod(shape))
            chunk = min(4096, max(256, 1 << max(0, nsteps - 1).bit_length()))
            while chunk > 8 and chunk * per_step > self.TABLE_BYTES:
                chunk //= 2
        self.chunk = chunk
        self.times = np.add.accumulate(np.concatenate([[0.0], np.full(nsteps + 1, dt)]))
        self.base = -1
        self.buf = np.empty(shape)
        # The loaded chunk, in place: step-start times T0 and half steps TH (NaN past the run's
        # end, so no time matches there) and the values R0, RH at them. The native callback
        # reads these very arrays (formation_mj.simulation._native), refilled by load() at chunk ends.
        self.T0, self.TH = np.full(chunk + 1, np.nan), np.full(chunk, np.nan)
        self.R0, self.RH = np.zeros((chunk + 1,) + tuple(shape)), np.zeros((chunk,) + tuple(shape))

    def load(self, step: int) -> None:
        """Samples the chunk that starts at ``step``."""
        self.base = step
        L0 = min(self.chunk + 1, len(self.times) - step)
        T0, TH = self.T0, self.TH
        T0[:] = np.nan
        TH[:] = np.nan
        T0[:L0] = self.times[step:step + L0]
        TH[:L0 - 1] = T0[:L0 - 1] + 0.5 * self.dt
        self.sample(T0[:L0], self.R0[:L0])
        if L0 > 1:
            self.sample(TH[:L0 - 1], self.RH[:L0 - 1])
        if self.kept is not None:  # the recorded steps k0, k0 + e, ... of this chunk, as slices
            e = self.keep_every
            k0, k1 = -(-step // e) * e, min(step + L0, len(self.kept[0]) * e)
            if k1 > k0:
                rows, src = slice(k0 // e, (k1 - 1) // e + 1), slice(k0 - step, k1 - step, e)
                self.kept[0][rows] = self.R0[src, 0]
                self.kept[1][rows] = self.R0[src, 1]

    def keep_rows(self, log_every: int, rows: int) -> None:
        """Keeps q_a^d and qdot_a^d of every recorded step (every ``log_every``-th, ``rows`` of
        them) as the chunks are sampled, when they take at most :data:`KEPT_BYTES`: the run's
        derived errors then read them instead of sampling the reference again. Before the first
        :meth:`load`."""
        shape = (rows,) + self.R0.shape[2:]
        if 2 * 8 * int(np.prod(shape)) <= self.KEPT_BYTES:
            self.kept, self.keep_every = (np.zeros(shape), np.zeros(shape)), log_every

    def at(self, step: int, t: float) -> np.ndarray:
        """q_a^d at time t during step ``step`` ((3, n, m), read-only use, valid until the
        next chunk is loaded)."""
        k = step - self.base
        if k < 0 or k >= self.chunk or self.base < 0:
            self.load(step)
            k = 0
        if t == self.T0[k]:
            return self.R0[k]
        if t == self.TH[k]:
            return self.RH[k]
        if t == self.T0[k + 1]:
            return self.R0[k + 1]
        return self.reference(t, out=self.buf)


class Sampled:
    """Adapts a vectorised ``sample(times)`` to the table's interface (``__call__(t, out)``)."""

    def __init__(self, sample):
        self.sample = sample

    def __call__(self, t: float, out: np.ndarray) -> np.ndarray:
        out[...] = self.sample(np.array([t]))[0]
        return out


class DisturbanceSource:
    """The disturbance forces F(t) (n, m), written to the plant's ``qfrc_applied`` at every
    integrator stage, and the controller's belief F^ = ``belief`` F (n, m).

    F is read from a table with the reference table's chunks and times (``refs``), so that one
    index finds both (the compiled callback reads them that way too)."""

    def __init__(self, disturbances, *, belief: float, refs: ReferenceTable, data, nsteps: int, n: int, m: int):
        self.disturbances = disturbances
        self.belief = belief
        self.table = ReferenceTable(Sampled(disturbances.sample), refs.dt, nsteps, (n, m), chunk=refs.chunk)
        self.applied = data.qfrc_applied.reshape(n, m)
        self.F_hat = np.zeros((n, m))

    def __call__(self, step: int, t: float) -> np.ndarray | None:
        """Applies F(t) and returns the controller's belief F^ (None when it believes 0)."""
        F = self.table.at(step, t)
        self.applied[:] = F
        if self.belief == 0.0:
            return None
        np.multiply(F, self.belief, out=self.F_hat)
        return self.F_hat
