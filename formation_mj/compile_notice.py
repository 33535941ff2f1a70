"""Notices of numba compiling the kernels.

The first run on a machine compiles the kernels it needs: the step loop and result kernels, the
control callback of its law family, a sensed run's sensing kernels (from about 12 s for the seed
scenario to under a minute for a sensed one, on 2 cores); numba caches them on disk, so later
runs load them in about a second. The code
that may compile marks the block with :func:`compiling`; it prints nothing itself. A front end
that wants the user told (the CLI) adds a listener, e.g. :func:`console`, which says so only
when a block takes long.
"""

from __future__ import annotations

import contextlib
import threading
import time

_LISTENERS: list = []


def listen(listener) -> callable:
    """Adds ``listener``: called with ``what`` when a :func:`compiling` block starts, it returns
    a callable that the block's end calls with the seconds it took. Returns the remover."""
    _LISTENERS.append(listener)
    return lambda: _LISTENERS.remove(listener)


@contextlib.contextmanager
def compiling(what: str):
    """Marks a block that may compile kernels (``what``: e.g. "the control kernels")."""
    start = time.perf_counter()
    ends = [listener(what) for listener in list(_LISTENERS)]
    try:
        yield
    finally:
        took = time.perf_counter() - start
        for end in ends:
            end(took)


def console(stream, *, after: float = 2.0):
    """A listener that writes to ``stream`` when a block has lasted ``after`` seconds (a line
    then, from a timer thread: numba holds the interpreter in Python code only part of the
    time), and the seconds it took at its end; a faster block (the kernels loaded from the
    cache) writes nothing."""

    def start(what: str):
        done, said = threading.Event(), []

        def note():
            if not done.wait(after):
                said.append(True)
                print(f"compiling {what} (once on this machine: numba caches the code for later runs) ...",
                      file=stream, flush=True)

        timer = threading.Thread(target=note, name="compile-notice", daemon=True)
        timer.start()

        def end(took: float) -> None:
            done.set()
            timer.join()
            if said:
                print(f"compiled {what} in {took:.0f} s", file=stream, flush=True)

        return end

    return start
