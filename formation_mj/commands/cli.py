"""The ``formation-mj`` command line (also ``python -m formation_mj``).

Exit codes: 0 success; 1 the outputs could not be written (disk full, read-only file system);
2 invalid input; 3 the simulation diverged; 130 interrupted (SIGINT or SIGTERM).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tomllib
from pathlib import Path

import numpy as np

from .. import __version__, compile_notice
from ..errors import FormationError
from ..outputs import EXIT_DIVERGED, EXIT_INTERRUPTED, EXIT_INVALID, EXIT_OK, EXIT_WRITE_FAILED  # noqa: F401
from ..outputs import OutputSet, error as _error, json_safe as _json_safe, partial_removed_note  # noqa: F401
from ..outputs import remove_created_empty_dirs
from ..model.bundled import SCENARIOS_DIR, scenario_path

#: The members of a `run` output set.
RUN_SUFFIXES = (".npz", ".rrd", ".png", ".mp4", ".json")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 2."""

    def error(self, message):
        print(f"error: {self.prog}: {message} (see --help)", file=sys.stderr)
        raise SystemExit(EXIT_INVALID)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="formation-mj", description="Formation control of multiple dynamical systems on MuJoCo.")
    p.add_argument("--version", action="version", version=f"formation-mj {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    r = sub.add_parser("run", help="run scenarios headlessly and write NAME.rrd/.npz/.json/.png (and .mp4)")
    r.add_argument("scenarios", nargs="+", metavar="SCENARIO", type=scenario_path)
    r.add_argument("--out", type=Path, default=Path("runs"), help="output directory (default: runs/)")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value (dotted key, TOML value); repeatable")
    r.add_argument("--video", action="store_true", help="also render NAME.mp4 (same as output.video = true)")
    r.add_argument("--video-frame", choices=("world", "group"), default=None,
                   help="the video's camera: 'world' follows the group, 'group' is fixed in the group's frame "
                        "(same as output.video_frame; implies --video)")
    r.add_argument("--no-rerun", action="store_true", help="do not write the .rrd recording")
    r.add_argument("--no-plot", action="store_true", help="do not write the NAME.png figure")
    r.add_argument("--quiet", action="store_true", help="no progress bar, no metrics table")

    v = sub.add_parser("validate", help="check scenario files (or sweep specs) without running them")
    v.add_argument("scenarios", nargs="+", metavar="SCENARIO", type=scenario_path)
    v.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")

    sub.add_parser("list", help="list the bundled scenarios")

    i = sub.add_parser("info", help="describe an agent MJCF file, how it is adapted, and whether it can be used")
    i.add_argument("agent", metavar="AGENT.xml")
    i.add_argument("--actuators", choices=("as_is", "torque"), default="as_is",
                   help="as agents.actuators: 'torque' makes every joint actuator a force motor")
    i.add_argument("--lock", dest="lock", action="append", default=[], metavar="PATTERN",
                   help="as agents.lock_joints: remove the joints matching a glob pattern; repeatable")
    i.add_argument("--base", choices=("as_is", "fixed"), default="as_is",
                   help="as agents.base: 'fixed' removes the root's free joint")
    i.add_argument("--timestep", type=float, default=0.01, help="timestep of the stable-gain bounds (default 0.01)")
    i.add_argument("--integrator", choices=("RK4", "Euler", "implicit", "implicitfast"), default="RK4",
                   help="integrator of the stable-gain bounds (default RK4)")

    w = sub.add_parser("view", help="open a recording in the rerun viewer")
    w.add_argument("recording", metavar="RUN.rrd", type=Path)
    w.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 and print its URL")
    w.add_argument("--port", type=int, default=9090, help="web viewer port (default 9090)")

    from .compare import add_arguments as _compare_arguments

    _compare_arguments(sub.add_parser("compare", help="run one scenario under several controllers, side by side"))

    from .sweep import add_arguments as _sweep_arguments
    from .tune import add_arguments as _tune_arguments

    _sweep_arguments(sub.add_parser("sweep", help="Monte-Carlo / grid sweep of a scenario, in parallel"))
    _tune_arguments(sub.add_parser("tune", help="optimise controller gains on a metric objective (CMA-ES)"))

    from .identify import add_arguments as _identify_arguments

    _identify_arguments(sub.add_parser("identify", help="identify the agents' masses (mujoco.sysid) -> NAME.estimate.toml"))
    return p


@contextlib.contextmanager
def _compile_notices(quiet: bool):
    """A line on stderr when numba compiles kernels for long (the first run on a machine)."""
    remove = None if quiet else compile_notice.listen(compile_notice.console(sys.stderr))
    try:
        yield
    finally:
        if remove is not None:
            remove()


def main(argv=None) -> int:
    try:
        with _sigterm_as_sigint():
            args = _parser().parse_args(argv)  # (imports the commands: Ctrl-C may come here already)
            command = {"run": cmd_run, "validate": cmd_validate, "list": cmd_list, "info": cmd_info,
                       "view": cmd_view, "compare": cmd_compare, "sweep": cmd_sweep,
                       "tune": cmd_tune, "identify": cmd_identify}[args.command]
            with _compile_notices(quiet=getattr(args, "quiet", False)):
                code = command(args)
            sys.stdout.flush()  # here, where a closed pipe can still be handled
            return code
    except FormationError as exc:
        _error(str(exc))
        return exc.exit_code
    except KeyboardInterrupt:
        _error("interrupted")
        return EXIT_INTERRUPTED
    except MemoryError:
        _error("out of memory (shorten the run, raise output.log_every or use fewer agents)")
        return EXIT_INVALID
    except BrokenPipeError:
        return _closed_stdout()
    finally:  # (a run that failed before writing: no empty --out of its own making is left)
        remove_created_empty_dirs()


def _closed_stdout() -> int:
    """The reader of stdout went away (``formation-mj list | head -3``): stop quietly, as a
    command in a pipe does. stdout is pointed at /dev/null so the interpreter's final flush of
    what is still buffered cannot raise again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return EXIT_OK


@contextlib.contextmanager
def _sigterm_as_sigint():
    """SIGTERM (``kill``, a job scheduler) stops a command the way Ctrl-C does: the run keeps
    what it has done and the output set is written or left as it was, never half-written."""
    import signal

    from ..outputs import raise_interrupt, signals_handled

    with signals_handled((signal.SIGTERM,), raise_interrupt):
        yield


def _load_all(paths, overrides):
    from ..model.scenario import load_scenario

    scenarios, failed = [], False
    for path in paths:
        try:
            scenarios.append(load_scenario(path, overrides))
        except FormationError as exc:  # (a sweep spec: "FILE: this is a sweep spec, not a scenario ...")
            _error(str(exc))
            failed = True
    return scenarios, failed


def cmd_validate(args) -> int:
    """Each argument in the order given: its errors, or its notes and one ``ok:`` line."""
    failed = False
    for path in args.scenarios:
        failed = not _validate_one(path, args.overrides) or failed
    return EXIT_INVALID if failed else EXIT_OK


def _validate_one(path, overrides) -> bool:
    """``validate`` of one scenario (or sweep spec): what ``run`` would refuse on this machine
    (the memory of its arrays included) as one-line errors, else its notes and ``ok:``."""
    from ..model.scenario import SweepSpecGiven, load_scenario

    try:
        sc = load_scenario(path, overrides)
        check_memory(sc)
    except SweepSpecGiven:  # checked as `sweep` checks it before running anything
        return _validate_sweep(path, overrides)
    except FormationError as exc:
        _error(str(exc))
        return False
    _agent_notes(sc)
    print(f"ok: {sc.source} ({sc.name}: {sc.n} x {sc.agents.info.path.name}, {sc.controller})")
    return True


def _validate_sweep(path, overrides) -> bool:
    """``validate`` on a sweep spec: the spec, its base and every run, as ``sweep`` checks them
    before it runs anything (the size cap and the memory of one run per core included)."""
    from .sweep import check_memory as check_sweep_memory, jobs, load_spec

    try:
        spec = load_spec(path, overrides)
        job_list = jobs(spec)
        check_sweep_memory(job_list, os.cpu_count() or 1)
    except FormationError as exc:
        _error(str(exc))
        return False
    for note in spec.notes:  # (an override every run replaces: as `sweep` says it)
        print(note, file=sys.stderr)
    base = os.path.normpath(spec.base_path)  # (scenarios/sweeps/../x.toml reads as scenarios/x.toml)
    print(f"ok: {path} (sweep spec {spec.name}: {len(job_list)} runs of {base}, each valid)")
    return True


def cmd_run(args) -> int:
    if args.video_frame is not None:
        args.overrides = list(args.overrides) + [f'output.video_frame="{args.video_frame}"']
        args.video = True
    scenarios, failed = _load_all(args.scenarios, args.overrides)
    if failed:
        return EXIT_INVALID
    names = [sc.name for sc in scenarios]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        _error(f"name: {', '.join(sorted(dup))} is used by more than one scenario (outputs would collide)")
        return EXIT_INVALID
    out = args.out
    for sc in scenarios:  # every name fits and --out is writable, before the first run
        OutputSet(out, sc.name, RUN_SUFFIXES).check()
        check_memory(sc)
    video_wanted = [args.video or sc.output.video for sc in scenarios]
    if any(video_wanted):
        from ..sinks.video import check_gl

        check_gl()
    with compile_notice.compiling("the step-loop and result kernels"):  # (the first run on a machine: seconds)
        from ..simulation import _native

        _native.warm_up()  # (a run's control callback: when its law family is known, with its own notice)
    status = EXIT_OK
    for sc, video in zip(scenarios, video_wanted):
        code = _run_one(sc, out, video=video, rerun=sc.output.rerun and not args.no_rerun, quiet=args.quiet,
                        plot=not args.no_plot)
        if code == EXIT_INTERRUPTED:
            return code
        status = max(status, code)
    return status


def _agent_notes(sc) -> None:
    """What MuJoCo's compiler warned of in the agent file and the estimate.model file (a
    deprecated attribute), and the events timed after the run's end, as notes."""
    from ..outputs import compile_note_lines, late_event_note_lines

    for line in compile_note_lines(sc) + late_event_note_lines(sc):
        print(line, file=sys.stderr)


def check_memory(sc) -> None:
    """Refuses (exit 2) a run whose arrays cannot fit in memory."""
    from ..simulation.memory import check_memory as _check

    _check(sc)


def _run_one(sc, out: Path, *, video: bool, rerun: bool, quiet: bool, plot: bool = True) -> int:
    if not quiet:
        _agent_notes(sc)
    with OutputSet(out, sc.name, RUN_SUFFIXES) as outs:
        code = _run_into(sc, outs, video=video, rerun=rerun, quiet=quiet, plot=plot)
        gone = outs.superseded()
        partial = outs.superseded_partial()
        partial_note = partial_removed_note(sc.name, out, partial) if partial else None  # (sized before they go)
    if gone and not quiet:  # (committed: the set in --out is one run's, an earlier run's extra members went)
        names = ", ".join(p.name for p in gone)
        print(f"note: removed {names} of the earlier {sc.name} run from {out}: this run did not write "
              f"{'it' if len(gone) == 1 else 'them'} (the files in {out} are always from one run)", file=sys.stderr)
    if partial_note and not quiet:
        print(partial_note, file=sys.stderr)
    return code


def _run_into(sc, outs: OutputSet, *, video: bool, rerun: bool, quiet: bool, plot: bool) -> int:
    from ..sinks import metrics as metrics_mod
    from ..simulation.runner import build_plant, run

    out = outs.out
    plant = build_plant(sc)
    bar = _progress(sc, quiet)
    try:
        result = run(sc, plant=plant, progress=bar.update if bar else None, catch_interrupt=True)
    finally:
        if bar:
            bar.close()
    m = metrics_mod.metrics_of(result, sc, plant=plant)
    m["interrupted"] = result.interrupted is not None
    m["interrupted_time"] = result.interrupted
    if sc.output.log_every > 1:  # (the sampled figures are of the rows the run kept, not of every step)
        m["recorded_every_steps"] = sc.output.log_every
        m["recorded_rows_note"] = recorded_rows_note(sc, m.get("integrals_from") == "every step")
    if result.interrupted is not None:  # NAME.partial.*: the earlier complete set stays as it was
        outs.divert_to_partial()
    outs.write(".npz", lambda p: np.savez(p, **result.arrays()))
    if rerun:
        from ..sinks.recording import write_recording

        outs.write(".rrd", lambda p: write_recording(p, sc, plant, result))
    if plot:
        from ..sinks.run_figure import write_run_figure

        outs.write(".png", lambda p: write_run_figure(p, sc, plant, result, m))
    if video:
        from ..sinks.video import write_video

        frames = _render_progress(sc, quiet)  # (rendering takes longer than simulating: seconds per 100 frames)
        try:
            outs.write(".mp4", lambda p: write_video(p, sc, plant, result,
                                                     progress=frames.update if frames else None))
        finally:
            if frames:
                frames.close()
    doc = {"formation_mj": __version__, "run_id": outs.run_id, "source": str(sc.source),
           "overrides": list(sc.overrides), "scenario": sc.resolved,  # (the file and what --set changed in it)
           "metrics": _json_safe(m),
           "outputs": {s.lstrip("."): str(p) for s, p in outs.written.items()} | {"json": str(outs.final(".json"))}}
    outs.write(".json", lambda p: p.write_text(json.dumps(doc, indent=2, allow_nan=False, default=float)))
    if not quiet:
        text = metrics_mod.table(m, f"{sc.name}: {sc.n} x {sc.agents.info.path.stem}, {sc.controller}, "
                                    f"{_simulated(sc, result)} -> {out}/{outs.target}.*",
                                 joint_types=sc.agents.info.joint_types)
        print(text if "recorded_rows_note" not in m else f"{text}\n  (note: {m['recorded_rows_note']})")
    if result.interrupted is not None:
        _error(f"{sc.name}: interrupted at t = {result.interrupted:.6g} s; the completed steps are in "
               f"{out}/{outs.target}.* (any earlier {sc.name}.* set is unchanged)")
        return EXIT_INTERRUPTED
    if result.diverged is not None:
        t, reason = result.diverged
        _error(f"{sc.name}: the simulation diverged in the step ending at t = {t:.4g} s ({reason}); "
               f"{out}/{outs.target}.* holds the rows recorded before it")
        return EXIT_DIVERGED
    return EXIT_OK


def recorded_rows_note(sc, exact_integrals: bool = True) -> str:
    """What ``output.log_every`` > 1 does to the metrics: the effort and TV(T) are of every step
    (the law stage's step sums, ``exact_integrals``), the other figures are sampled at the recorded rows."""
    k = sc.output.log_every
    every = f"every {k} steps ({k * sc.sim.timestep:.6g} s, output.log_every)"
    if not exact_integrals:  # (a run without step sums: the integrals are the rows' too)
        return (f"effort, RMS, TV(T), settling and saturation are over the recorded rows, {every}, not over every "
                f"step: a fast transient (the t = 0 force spike) counts as lasting {k} steps; output.log_every = 1 "
                "gives the exact figures")
    return (f"effort and TV(T) are of every step; settling times, maxima, bands, RMS and saturation are sampled at "
            f"the recorded rows, {every}: a peak between two rows is missed and a settling time is a row's time; "
            "output.log_every = 1 samples them at every step")


def _simulated(sc, result) -> str:
    """The simulated time: the duration, or where an interrupted or diverged run stopped."""
    if result.interrupted is None and result.diverged is None:
        return f"{sc.duration:g} s"
    return f"{float(result.t[-1]):.6g} of {sc.duration:g} s"


def _progress(sc, quiet: bool):
    if quiet:
        return None
    steps = int(round(sc.duration / sc.sim.timestep))
    if not sys.stderr.isatty():
        return _LogProgress(sc.name, steps)
    return _Bar(steps, sc.name, "step")


class _Bar:
    """Progress on a terminal: a tqdm bar on stderr of ``total`` units, shown after 2 s."""

    def __init__(self, total: int, desc: str, unit: str):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=desc, unit=unit, delay=2.0, file=sys.stderr, dynamic_ncols=True,
                        leave=False)

    def update(self, k, n):
        self.bar.update(k - self.bar.n)

    def close(self):
        self.bar.close()


def _render_progress(sc, quiet: bool):
    """The video sink's progress, as the simulation's (:func:`_progress`): first a stage line saying
    how many frames at what size, then a bar on a terminal or a line at each tenth of the frames."""
    if quiet:
        return None
    from ..sinks.video import frame_times, video_size

    frames = len(frame_times(sc.duration, int(sc.output.fps)))
    width, height = video_size(sc.output.width, sc.output.height)
    print(f"{sc.name}: rendering video, {frames} frames at {width}x{height}, {int(sc.output.fps)} fps",
          file=sys.stderr, flush=True)
    if not sys.stderr.isatty():
        return _LogProgress(sc.name, frames, doing="rendering video", unit="frames")
    return _Bar(frames, f"{sc.name} video", "frame")


class _LogProgress:
    """Progress for a stderr that is not a terminal (a log, a pipe): one line at each tenth of
    the steps (or frames), the last one included, so a long run shows that it is simulating (or
    rendering) without filling the log, and the log says when a stage ended."""

    def __init__(self, name: str, steps: int, *, doing: str = "simulating", unit: str = "steps"):
        self.name, self.steps, self.next = name, steps, 1
        self.doing, self.unit = doing, unit

    def update(self, k, n):
        if self.next <= 10 and k * 10 >= self.next * n:
            print(f"{self.name}: {self.doing}, {k}/{n} {self.unit} ({k * 100 // n} %)", file=sys.stderr, flush=True)
            self.next = k * 10 // n + 1

    def close(self):
        pass


def cmd_list(args) -> int:
    for path in sorted(SCENARIOS_DIR.glob("*.toml")):
        try:
            data = tomllib.loads(path.read_text())
            desc = data.get("description", "") if isinstance(data.get("description", ""), str) else ""
        except (OSError, tomllib.TOMLDecodeError):
            desc = "(unreadable)"
        print(f"{path.stem:<28} {desc}")
    return EXIT_OK


def cmd_info(args) -> int:
    import math

    from ..model.agents import bundled_agents, examine_agent, not_found_hint, resolve_agent_path
    from ..errors import ModelError
    from ..model.robots import Adaptation

    if not (math.isfinite(args.timestep) and args.timestep > 0):
        _error(f"--timestep {args.timestep:g}: must be a positive number of seconds")
        return EXIT_INVALID
    if not args.agent.strip():
        _error(f"AGENT.xml {args.agent!r}: empty; give an agent MJCF file or a bundled agent's name "
               f"({', '.join(bundled_agents())})")
        return EXIT_INVALID
    path = resolve_agent_path(args.agent, Path.cwd())
    adaptation = Adaptation(actuators=args.actuators, lock_joints=tuple(args.lock), base=args.base)
    try:
        info = examine_agent(path, adaptation=adaptation)
    except ModelError as exc:
        if not path.exists():
            raise ModelError(path, f"file not found{not_found_hint(args.agent)}") from None
        if path.suffix.lower() == ".toml" and exc.reason.startswith("not an MJCF file"):
            raise ModelError(path, "a TOML file, not an agent MJCF file: info describes one agent's .xml "
                                   "(`formation-mj validate` checks a scenario)") from None
        raise exc
    print(info.describe(timestep=args.timestep, integrator=args.integrator))
    if info.problems:
        raise ModelError(path, "; ".join(info.problems))
    return EXIT_OK


def cmd_compare(args) -> int:
    from .compare import cmd

    return cmd(args)


def cmd_sweep(args) -> int:
    from .sweep import cmd

    return cmd(args)


def cmd_tune(args) -> int:
    from .tune import cmd

    return cmd(args)


def cmd_identify(args) -> int:
    from .identify import cmd

    return cmd(args)


def cmd_view(args) -> int:
    from ..inputs import NotRegular, check_regular

    try:
        check_regular(args.recording, limit=1 << 50)
    except NotRegular as exc:
        _error(f"{args.recording}: {'no such recording' if 'not found' in str(exc) else exc}")
        return EXIT_INVALID
    if not 1 <= args.port <= 65535:
        _error(f"--port {args.port}: must be between 1 and 65535")
        return EXIT_INVALID
    from ..sinks.viewer import check_recording, view

    check_recording(args.recording)

    return view(args.recording, web=args.web, port=args.port)


if __name__ == "__main__":
    sys.exit(main())
