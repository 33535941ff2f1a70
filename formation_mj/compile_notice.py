"""Notices of numba compiling the kernels.

The first run on a machine compiles the kernels it needs: the step loop and result kernels, the
control callback of its law family, a sensed run's sensing kernels (from about 12 s for the seed
scenario to under a minute for a sensed one, on 2 cores); numba caches them on disk, so later
runs load them in about a second. The code
that may compile marks the block with :func:`compiling`; it prints nothing itself. A front end
that wants the user told (the CLI) adds a listener, e.g. :func:`console`, which says so only
when a block takes long.

Compiled or loaded. A slow machine can take over 2 s just to load cached kernels, so the
in-progress line says "compiling or loading". At the block's end, a numba compile event
(``numba:compile``, fired by a dispatcher on a cache miss) during it means something compiled;
none means nothing seen compiled, but a ``cfunc`` compiles without that event, so the end line
is then neutral ("ready") rather than claiming the cache.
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
    """Marks a block that may compile kernels (``what``: e.g. "the control kernels"). Each
    listener's end is called with the seconds it took and ``compiled``: True when numba
    compiled (a ``numba:compile`` event in the block), None when that is not known."""
    start = time.perf_counter()
    ends = [listener(what) for listener in list(_LISTENERS)]
    seen: list = []
    try:
        with _compile_events(seen) if ends else contextlib.nullcontext():
            yield
    finally:
        took = time.perf_counter() - start
        for end in ends:
            end(took, compiled=True if seen else None)


def _compile_events(seen: list):
    """A context in which each numba compile (a dispatcher's cache miss) appends to ``seen``."""
    from numba.core import event

    class _Seen(event.Listener):
        def on_start(self, ev):
            seen.append(ev)

        def on_end(self, ev):
            pass

    return event.install_listener("numba:compile", _Seen())


def console(stream, *, after: float = 2.0):
    """A listener that writes to ``stream`` when a block has lasted ``after`` seconds (a line
    then, from a timer thread: numba holds the interpreter in Python code only part of the
    time), and the seconds it took at its end; a faster block (the kernels loaded from the
    cache) writes nothing. The line while it runs says "compiling or loading" (a slow
    machine can take that long to load cached kernels); the end line says "compiled" only when
    numba reported a compile, else "ready" (compiled or loaded)."""

    def start(what: str):
        done, said = threading.Event(), []

        def note():
            if not done.wait(after):
                said.append(True)
                print(f"compiling or loading {what} (compiled once on this machine, then loaded from "
                      "numba's cache) ...", file=stream, flush=True)

        timer = threading.Thread(target=note, name="compile-notice", daemon=True)
        timer.start()

        def end(took: float, compiled: bool | None = None) -> None:
            done.set()
            timer.join()
            if said:
                done_line = (f"compiled {what} in {took:.0f} s" if compiled else
                             f"{what} ready in {took:.0f} s (compiled or loaded from numba's cache)")
                print(done_line, file=stream, flush=True)

        return end

    return start
