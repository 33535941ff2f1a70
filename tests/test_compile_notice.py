"""Notices of numba compiling: said on the console only when a block takes long."""

from __future__ import annotations

import io
import threading

from formation_mj import compile_notice


class _Stream(io.StringIO):
    """A stream that sets ``written`` at its first write."""

    def __init__(self):
        super().__init__()
        self.written = threading.Event()

    def write(self, s):
        n = super().write(s)
        self.written.set()
        return n


def test_a_long_block_is_announced_while_it_runs_and_timed_at_its_end():
    stream = _Stream()
    remove = compile_notice.listen(compile_notice.console(stream, after=0.0))
    try:
        with compile_notice.compiling("the test kernels"):
            assert stream.written.wait(60)  # the notice comes while the block still runs (bound: 2 loaded cores)
            during = stream.getvalue()
    finally:
        remove()
    lines = stream.getvalue().splitlines()
    # (a slow machine takes over 2 s to load cached kernels too: the line is true of both)
    assert during == ("compiling or loading the test kernels (compiled once on this machine, then loaded from "
                      "numba's cache) ...\n")
    # nothing compiled in the block: the end line does not say "compiled"
    assert len(lines) == 2 and lines[1].startswith("the test kernels ready in ") and lines[1].endswith(
        " s (compiled or loaded from numba's cache)"), lines


def test_the_end_line_says_compiled_when_numba_compiled_in_the_block():
    """A numba compile (a dispatcher's cache miss: a fresh, uncached njit function) in the block
    is reported as 'compiled'."""
    import numba

    @numba.njit(cache=False)
    def fresh(x):
        return x + 1

    stream = _Stream()
    remove = compile_notice.listen(compile_notice.console(stream, after=0.0))
    try:
        with compile_notice.compiling("the fresh kernel"):
            assert stream.written.wait(60)
            assert fresh(1) == 2
    finally:
        remove()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2 and lines[1].startswith("compiled the fresh kernel in "), lines


def test_a_quick_block_says_nothing_and_without_a_listener_nothing_is_written():
    stream = _Stream()
    remove = compile_notice.listen(compile_notice.console(stream, after=3600.0))
    try:
        with compile_notice.compiling("the cached kernels"):
            pass
    finally:
        remove()
    with compile_notice.compiling("unheard"):  # no listener left: nothing to call
        pass
    assert stream.getvalue() == "" and compile_notice._LISTENERS == []


def test_the_run_command_announces_a_long_compile_on_stderr(tmp_path, monkeypatch, capsys):
    """The CLI listens for the whole command (not with --quiet); the kernels are cached here,
    so the warm-up is made slow instead."""
    from formation_mj.commands.cli import main
    from formation_mj.simulation import _native

    gate = threading.Event()
    monkeypatch.setattr(_native, "warm_up", lambda: gate.wait(60))
    monkeypatch.setattr(compile_notice, "console", _console_opening(gate))
    monkeypatch.chdir(tmp_path)
    code = main(["run", "seed_ch6_ct", "--set", "duration=0.1", "--out", "out", "--no-rerun", "--no-plot"])
    err = capsys.readouterr().err
    assert code == 0 and "compiling or loading the step-loop and result kernels (compiled once" in err
    assert "the step-loop and result kernels ready in" in err  # (warm_up is the gate here: nothing compiled)
    assert compile_notice._LISTENERS == []


def test_a_run_announces_the_compile_of_its_control_callback_by_law_family(tmp_path, monkeypatch, capsys):
    """The control callback is compiled when the run's law family is known (the seed's:
    point-mass computed torque), under its own notice; cached here, so it is made slow."""
    from formation_mj.commands.cli import main
    from formation_mj.simulation import _kernels

    gate = threading.Event()
    real = _kernels._compile_control

    def slow(family=_kernels.GENERAL):
        gate.wait(60)
        return real(family)

    monkeypatch.setattr(_kernels, "_compile_control", slow)
    monkeypatch.setattr(compile_notice, "console", _console_opening(gate, "compiling or loading the control kernels"))
    monkeypatch.chdir(tmp_path)
    code = main(["run", "seed_ch6_ct", "--set", "duration=0.1", "--out", "out", "--no-rerun", "--no-plot"])
    err = capsys.readouterr().err
    assert code == 0 and "compiling or loading the control kernels (point-mass computed torque) (compiled once" in err
    # (loaded from the cache here, or compiled if the cache was stale: either way the end is said)
    assert ("the control kernels (point-mass computed torque) ready in" in err
            or "compiled the control kernels (point-mass computed torque) in" in err), err
    assert compile_notice._LISTENERS == []


def _console_opening(gate, opens="compiling"):
    """compile_notice.console with no delay, which opens ``gate`` once it has said a line that
    starts with ``opens``."""
    real = compile_notice.console

    def console(stream, *, after=2.0):
        class Opening(io.TextIOBase):
            def write(self, s):
                stream.write(s)
                if s.startswith(opens):
                    gate.set()
                return len(s)

        return real(Opening(), after=0.0)

    return console

