"""Where every command's results go: exit codes, one-line errors, output names and output sets.

Below the CLI and every command (``run``, ``compare``, ``sweep``, ``tune``, ``identify`` import
it; none of them imports :mod:`formation_mj.commands.cli`).

An **output set** is the files one command writes for one stem, e.g. ``NAME.npz``,
``NAME.rrd``, ``NAME.mp4`` and ``NAME.json`` of ``run``. :class:`OutputSet` is the only place
that builds their paths (a checked file stem + a fixed suffix, directly in ``--out``, so no
scenario value can make a path that leaves ``--out``) and the only place that writes them:

1. Before any simulation: the stem is checked (:func:`check_name`), every name must fit the
   file system's limits, ``--out`` is created and must be a writable directory, and the set is
   locked (``--out/.STEM.lock``, ``flock``): a second process writing the same set refuses at
   once, with a message, before it runs anything.
2. Files are written into a private staging directory created by :func:`tempfile.mkdtemp` in
   ``--out`` (exclusive creation, mode 0700; each file is created inside it with ``O_EXCL |
   O_NOFOLLOW``), so no temporary name can be predicted or planted.
3. Commit: the staging directory is renamed, in one ``rename``, to ``.STEM.fmj-commit``; from
   that moment the new set is decided. Its files then replace the old ones, and members of the
   set this run did not produce (an ``.mp4`` of an earlier run with ``--video``, say) are
   removed, so the set in ``--out`` is always from one run (a complete set also removes the
   ``STEM.partial`` set of an interrupted run, see 4). SIGINT and SIGTERM are held back
   during the commit. A process killed during the commit leaves ``.STEM.fmj-commit`` behind:
   the next command that opens any set in that directory completes it (roll forward), and
   removes the staging directories of dead runs (and the ``.NAME.tmp-PID.*`` files of older
   versions) too.
4. On any failure before the commit the staging directory is removed: the earlier set is
   untouched. A run that stopped early (Ctrl-C, SIGTERM) and keeps what it did calls
   :meth:`OutputSet.divert_to_partial`: its files become the set ``STEM.partial + suffix``,
   beside the earlier complete set, which stays as it was; the next complete set removes them. An ``OSError`` while writing (disk full, read-only file system) becomes one
   :class:`OutputError` line.

Every JSON document of a set carries the set's ``run_id`` (see :attr:`OutputSet.run_id`).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import shutil
import signal
import tempfile
import uuid
from pathlib import Path

import numpy as np

from .errors import FormationError, ScenarioError

EXIT_OK, EXIT_WRITE_FAILED, EXIT_INVALID, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

#: File stems: letters, digits, '_', '.', '-' only, matched in full (no trailing newline).
NAME_RE = re.compile(r"[A-Za-z0-9_.-]+")
#: The longest stem a scenario, a sweep or a compare may name (well below NAME_MAX = 255 with
#: the longest suffix and the staging directory's name).
NAME_MAX_CHARS = 128
#: What an interrupted run's stem gets: its outputs are ``STEM.partial + suffix``, next to (never
#: over) the earlier complete set ``STEM + suffix``.
PARTIAL = ".partial"
_COMMIT = "fmj-commit"
_STAGING = "fmj-"
_OLD_TMP = re.compile(r"^\.(?P<stem>.+)\.tmp-(?P<pid>\d+)\.[A-Za-z0-9.]+$")


class OutputError(FormationError):
    """The outputs could not be written (exit 1): a full disk, a read-only file system."""

    exit_code = EXIT_WRITE_FAILED


class OutputBusy(FormationError):
    """Another process is writing the same output set (exit 2)."""


def error(message: str) -> None:
    """Prints ``error: MESSAGE`` on stderr (the CLI's one-line error format); a message of several
    lines (:class:`~formation_mj.errors.ScenarioErrors`: one problem a line) as one such line each."""
    import sys

    for line in message.splitlines() or [""]:
        print(f"error: {line}", file=sys.stderr)


def compile_note_lines(scenario) -> list[str]:
    """What MuJoCo's compiler warned of (a deprecated attribute) in the scenario's agent file
    and its ``estimate.model`` file, one line each, ``note: FILE: NOTE``: the notes ``run``,
    ``validate``, ``compare`` and ``identify`` print on stderr."""
    lines = [f"note: {scenario.agents.model}: {n}" for n in scenario.agents.info.compile_notes]
    est = scenario.estimate
    lines += [f"note: {est.model}: {n}" for n in est.compile_notes]
    return list(dict.fromkeys(lines))


def late_event_note_lines(scenario) -> list[str]:
    """Events timed at or after the run's end (``duration``), one line each, ``note: FIELD = T s
    is after the run's end (D s): ...``: a disturbance's start or a kick's time (it never acts), a
    formation transition's start (it never begins) or end (it is cut short). Not errors: a user
    may shorten the duration on purpose; ``run`` and ``validate`` print them on stderr."""
    end = float(scenario.duration)

    def line(field, t, what):
        when = "at" if t == end else "after"
        return f"note: {field} = {t:g} s is {when} the run's end ({end:g} s): {what}"

    lines = []
    for k, d in enumerate(scenario.disturbances.entries if scenario.disturbances else ()):
        if d.start >= end:
            lines.append(line(f"disturbances[{k}].start", d.start, "it never acts"))
        elif d.kind == "kick" and d.time >= end:
            lines.append(line(f"disturbances[{k}].time", d.time, "it never acts"))
    for k, tr in enumerate(scenario.reference.formation.transitions):
        if tr.start >= end:
            lines.append(line(f"formation.transitions[{k}].start", tr.start, "it never begins"))
        elif tr.end > end:
            lines.append(line(f"formation.transitions[{k}].end", tr.end,
                              "the transition is cut short, the formation never reaches its 'to'"))
    return lines


def json_safe(value):
    """Non-finite floats (a diverged run's effort, say) become JSON null."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (float, np.floating)) and not np.isfinite(value):
        return None
    return value


def check_name(name, *, source=None, key: str = "name") -> str:
    """A file stem: ``NAME_RE`` in full, not ``.``/``..``, at most :data:`NAME_MAX_CHARS`.

    Raises:
        ScenarioError: naming ``source`` and ``key``.
    """
    if not isinstance(name, str):
        raise ScenarioError(source, key, f"expected a string, got {type(name).__name__}")
    if not NAME_RE.fullmatch(name):
        bad = next((c for c in name if not NAME_RE.fullmatch(c)), name[-1:] or "")
        what = "is empty" if not name else f"contains {bad!r}"
        raise ScenarioError(source, key, f"{_short(name)} {what}: a name may use only letters, digits, '_', '.' "
                                         "and '-' (it is a file stem, not a path)")
    if name[0] in ".-":
        raise ScenarioError(source, key, f"{_short(name)} starts with {name[0]!r}: a name must start with a letter, "
                                         "a digit or '_' (a leading '.' makes hidden files, a leading '-' file "
                                         "names that read as options)")
    if name.endswith(PARTIAL):
        raise ScenarioError(source, key, f"{_short(name)} ends with {PARTIAL!r}, which marks the outputs of an "
                                         "interrupted run; choose another name")
    if len(name) > NAME_MAX_CHARS:
        raise ScenarioError(source, key, f"{len(name)} characters is too long for a file stem "
                                         f"(at most {NAME_MAX_CHARS})")
    return name


def counted(n: int, noun: str) -> str:
    """``n`` and ``noun``, plural unless ``n`` is 1: "1 evaluation", "3 evaluations" (a noun of
    several words pluralises its first: "1 worker process", "2 worker processes" reads
    ``noun="worker process"``; its plural adds "es" after s, x, sh, ch)."""
    if n == 1:
        return f"1 {noun}"
    return f"{n} {noun}{'es' if noun.endswith(('s', 'x', 'sh', 'ch')) else 's'}"


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


#: the folders :func:`prepare_out_dir` created in this process, outermost first (a failed command
#: removes the ones still empty: :func:`remove_created_empty_dirs`)
_CREATED: list[Path] = []


def prepare_out_dir(out: Path, flag: str = "--out") -> Path:
    """Creates ``out`` (with parents) and checks it is a writable directory; returns it. The
    folders it creates are remembered (:func:`remove_created_empty_dirs`).

    Raises:
        FormationError: one line naming ``flag`` (exit 2).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FormationError(f"{flag} {out}: exists and is not a directory")
    missing = _missing_dirs(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FormationError(f"{flag} {out}: cannot create it ({exc.strerror})") from None
    _CREATED.extend(p for p in missing if p not in _CREATED)
    try:  # writable for real (root ignores the permission bits, a read-only mount does not)
        fd, probe = tempfile.mkstemp(prefix=f".{_STAGING}probe-", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise FormationError(f"{flag} {out}: not writable ({exc.strerror})") from None
    return out


def _missing_dirs(out: Path) -> list[Path]:
    """``out`` and those of its parents that do not exist yet, outermost first (absolute)."""
    missing, p = [], Path(os.path.abspath(out))
    while not os.path.lexists(p) and p != p.parent:
        missing.append(p)
        p = p.parent
    return missing[::-1]


def remove_created_empty_dirs() -> list[Path]:
    """Removes the folders :func:`prepare_out_dir` created in this process that are still empty
    (innermost first: a run that failed before writing anything leaves no empty ``--out``; a
    folder that was there before, or holds anything, stays). Returns the removed ones."""
    removed = []
    for p in reversed(_CREATED):
        try:
            os.rmdir(p)  # (only an empty directory: never anything in it)
        except OSError:
            continue
        removed.append(p)
    _CREATED.clear()
    return removed


def _name_max(out: Path) -> int:
    try:
        return os.pathconf(out, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def _path_max(out: Path) -> int:
    try:
        return os.pathconf(out, "PC_PATH_MAX")
    except (OSError, ValueError):
        return 4096


def check_fits(out: Path, names, flag: str = "--out") -> None:
    """Every file name in ``names`` fits the file system of ``out`` (name and whole path)."""
    limit, path_limit = _name_max(out), _path_max(out)
    base = len(os.fsencode(str(Path(out).resolve())))
    for name in names:
        size = len(os.fsencode(name))
        if size > limit:
            raise FormationError(f"{flag} {out}: the output name {name[:40]}... is {size} bytes, more than the "
                                 f"file system allows ({limit}); use a shorter name")
        if base + 1 + size >= path_limit:
            raise FormationError(f"{flag} {out}: the path of {name} would be longer than {path_limit} bytes")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class _Lock:
    """An exclusive, non-blocking ``flock`` on ``DIR/.STEM.lock`` (removed again on release)."""

    def __init__(self, out: Path, stem: str):
        self.path = out / f".{stem}.lock"
        self.fd = None

    def try_acquire(self) -> bool:
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                if exc.errno == errno.ELOOP:
                    raise FormationError(f"{self.path}: is a symbolic link; remove it") from None
                raise
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                return False
            try:  # the file may have been removed by its last holder after we opened it
                same = os.stat(self.path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                self.fd = fd
                return True
            os.close(fd)

    def holder(self) -> str:
        try:
            return self.path.read_text().strip() or "?"
        except OSError:
            return "?"

    def release(self) -> None:
        if self.fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        os.close(self.fd)
        self.fd = None


@contextlib.contextmanager
def signals_handled(signals, handler):
    """Installs ``handler`` for ``signals`` for the block (main thread only: elsewhere Python
    cannot set handlers, and the block runs unchanged); yields {signal: previous handler} and
    restores those after it. The one place the commands and the viewer swap signal handlers."""
    import threading

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in signals:
            try:
                previous[sig] = signal.signal(sig, handler)
            except (ValueError, OSError):
                pass
    try:
        yield previous
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def raise_interrupt(signum, frame):
    """A signal handler that stops the command the way Ctrl-C does."""
    raise KeyboardInterrupt


@contextlib.contextmanager
def _signals_held():
    """SIGINT and SIGTERM that arrive in the block take effect after it (the commit is not cut
    in two): their handlers are swapped for ones that note the signal, and the noted signal is
    then handed to the handler that was there before (the CLI's: KeyboardInterrupt)."""
    noted = []
    with signals_handled((signal.SIGINT, signal.SIGTERM), lambda signum, frame: noted.append(signum)) as previous:
        yield
    if noted:
        old = previous.get(noted[0])
        if callable(old):
            old(noted[0], None)
        elif old == signal.SIG_DFL and noted[0] == signal.SIGINT:
            raise KeyboardInterrupt
        elif old == signal.SIG_DFL:
            os.kill(os.getpid(), noted[0])


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def _roll_forward(out: Path, commit: Path) -> None:
    """Completes a decided commit: its files replace the set's, the set's other members go."""
    try:
        manifest = json.loads((commit / ".manifest").read_text())
    except (OSError, ValueError):
        manifest = None
    if not isinstance(manifest, dict):  # renamed before the manifest: cannot happen; be safe
        _remove(commit)
        return
    for name in manifest.get("remove", []):
        if _safe_member(name):
            _remove(out / name)
    for name in manifest.get("files", []):
        if not _safe_member(name):
            continue
        src, dst = commit / name, out / name
        if not src.exists() and not src.is_symlink():
            continue  # moved already (a commit resumed after a kill)
        if src.is_dir() and dst.is_dir() and not dst.is_symlink():
            old = commit / f".old-{name}"
            _remove(old)
            os.rename(dst, old)
        os.replace(src, dst)
    _remove(commit)


def _safe_member(name) -> bool:
    return isinstance(name, str) and "/" not in name and name not in ("", ".", "..") and "\0" not in name


def _stem_of(staging: Path) -> str | None:
    try:
        return (staging / ".stem").read_text()
    except OSError:
        return None


def recover(out: Path, stem: str | None = None) -> None:
    """Completes the decided commits and removes the staging directories of dead runs in
    ``out`` (for ``stem`` only, which the caller has locked, or for every set not locked by a
    live process), and the ``.NAME.tmp-PID.*`` files older versions left behind."""
    try:
        entries = list(os.scandir(out))
    except OSError:
        return
    for entry in entries:
        name = entry.name
        if not name.startswith("."):
            continue
        old = _OLD_TMP.match(name)
        if old and entry.is_file(follow_symlinks=False) and not _pid_alive(int(old["pid"])):
            with contextlib.suppress(OSError):
                os.unlink(entry.path)
            continue
        if f".{_STAGING}" not in name or not entry.is_dir(follow_symlinks=False):
            continue
        owner = _stem_of(Path(entry.path))
        if owner is None or not name.startswith(f".{owner}.{_STAGING}"):
            continue
        if owner == stem:
            _recover_one(out, Path(entry.path), owner)
        else:
            lock = _Lock(out, owner)
            try:
                if not lock.try_acquire():
                    continue  # a live process owns it
            except (FormationError, OSError):
                continue
            try:
                _recover_one(out, Path(entry.path), owner)
            finally:
                lock.release()


def _recover_one(out: Path, path: Path, stem: str) -> None:
    if path.name == f".{stem}.{_COMMIT}":
        with _signals_held():
            _roll_forward(out, path)
    else:
        _remove(path)


class OutputSet:
    """The files ``out/STEM + suffix`` for the given suffixes, written all together or not at all.

    Use as a context manager around the work *and* the writes::

        with OutputSet(out, name, (".npz", ".json")) as outs:   # checked, locked, staged
            ...                                                 # run
            outs.write(".npz", lambda p: np.savez(p, **arrays))
            outs.write(".json", lambda p: p.write_text(text))
        # committed here; on an exception nothing in `out` has changed

    Args:
        out: the output directory (``--out``).
        stem: the file stem (checked with :func:`check_name`).
        suffixes: every member the set can have (a suffix may name a directory, e.g. ``.runs``).
        flag: how the output directory is called in messages.
        extra_names: further names that will be written inside a directory member, only
            checked for length (sweep's per-run files).
    """

    def __init__(self, out, stem: str, suffixes, *, flag: str = "--out", extra_names=()):
        self.out = Path(out)
        self.stem = check_name(stem, key="name")
        self.suffixes = tuple(suffixes)
        self.flag = flag
        self.extra_names = tuple(extra_names)
        self.run_id = uuid.uuid4().hex
        self.target = self.stem  # the stem the files get: STEM, or STEM.partial (:meth:`divert_to_partial`)
        self._lock = None
        self._staging = None
        self._written: list[str] = []

    # ------------------------------------------------------------------ paths
    def final(self, suffix: str) -> Path:
        """Where the member ``suffix`` ends up (for documents that name their files)."""
        if suffix not in self.suffixes:
            raise ValueError(f"{suffix!r} is not a member of this output set {self.suffixes}")
        path = self.out / f"{self.target}{suffix}"
        if path.parent != self.out or path.name != f"{self.target}{suffix}":  # cannot happen: checked stem
            raise FormationError(f"{self.flag} {self.out}: output {path} would leave the directory")
        return path

    def check(self) -> None:
        """Everything that can be checked without locking: the names fit, ``out`` is writable."""
        names = [f"{self.stem}{p}{s}" for p in ("", PARTIAL) for s in self.suffixes] + [f".{self.stem}.lock",
                                                             f".{self.stem}.{_COMMIT}", f".{self.stem}.{_STAGING}XXXXXXXX"]
        prepare_out_dir(self.out, self.flag)
        check_fits(self.out, names + list(self.extra_names), self.flag)

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> "OutputSet":
        self.check()
        self._lock = _Lock(self.out, self.stem)
        try:
            got = self._lock.try_acquire()
        except OSError as exc:
            raise FormationError(f"{self.flag} {self.out}: cannot lock the output set ({exc.strerror})") from None
        if not got:
            holder = self._lock.holder()
            self._lock = None
            raise OutputBusy(f"{self.flag} {self.out}: another formation-mj process (pid {holder}) is writing "
                             f"{self.stem}.*; wait for it to finish or use another {self.flag}")
        try:
            recover(self.out, self.stem)
            self._staging = Path(tempfile.mkdtemp(prefix=f".{self.stem}.{_STAGING}", dir=self.out))
            (self._staging / ".stem").write_text(self.stem)
        except OSError as exc:
            self._abort()
            raise FormationError(f"{self.flag} {self.out}: not writable ({exc.strerror})") from None
        except BaseException:
            self._abort()
            raise
        return self

    def __exit__(self, kind, exc, tb) -> bool:
        if kind is not None:
            self._abort()
            return False
        try:
            self._commit()
        except OSError as err:
            self._abort()
            raise OutputError(f"{self.flag} {self.out}: cannot write {self.target}.* ({_describe(err)}); "
                              "the earlier outputs are unchanged") from None
        finally:
            if self._lock is not None:
                self._lock.release()
                self._lock = None
        return False

    def staging_path(self, suffix: str) -> Path:
        """Where the member ``suffix`` is staged (for writers that fill a directory member)."""
        self.final(suffix)
        if self._staging is None:
            raise RuntimeError("the output set is not open")
        return self._staging / f"{self.target}{suffix}"

    def write(self, suffix: str, writer) -> Path:
        """Stages one member: ``writer(path)`` writes the file at ``path`` (a new, empty regular
        file created exclusively, with the member's suffix). Returns the final path."""
        final = self.final(suffix)
        path = self.staging_path(suffix)
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644))
            writer(path)
        except OSError as err:
            raise OutputError(f"cannot write {final} ({_describe(err)}); the earlier outputs are unchanged") \
                from None
        if suffix not in self._written:
            self._written.append(suffix)
        return final

    def add_dir(self, suffix: str) -> Path:
        """Creates the directory member ``suffix`` in the staging area and returns its staged
        path (fill it, then it is committed with the rest)."""
        path = self.staging_path(suffix)
        try:
            path.mkdir()
        except OSError as err:
            raise OutputError(f"cannot write {self.final(suffix)} ({_describe(err)})") from None
        if suffix not in self._written:
            self._written.append(suffix)
        return path

    def divert_to_partial(self) -> None:
        """The run stopped early (Ctrl-C, SIGTERM): its members are written as
        ``STEM.partial + suffix`` instead, so the earlier complete set ``STEM + suffix`` stays as
        it was (a complete run later removes the ``.partial`` files). Members staged already
        (a directory filled while the work ran) are renamed in the staging area: paths returned
        for them before are stale after this call."""
        if self.partial:
            return
        target = f"{self.stem}{PARTIAL}"
        if self._staging is not None:
            for suffix in self._written:
                os.rename(self._staging / f"{self.stem}{suffix}", self._staging / f"{target}{suffix}")
        self.target = target

    @property
    def partial(self) -> bool:
        """True after :meth:`divert_to_partial`."""
        return self.target != self.stem

    @property
    def written(self) -> dict:
        """{suffix: final path} of the members staged so far."""
        return {s: self.final(s) for s in self._written}

    def superseded(self) -> list[Path]:
        """The earlier set's members that the commit will remove because this run has not
        written them (an ``.rrd`` when this run has ``--no-rerun``): a complete set's own
        suffixes only (a partial set never touches the complete one)."""
        if self.partial:
            return []
        return [self.out / f"{self.stem}{s}" for s in self.suffixes
                if s not in self._written and os.path.lexists(self.out / f"{self.stem}{s}")]

    def superseded_partial(self) -> list[Path]:
        """The ``STEM.partial + suffix`` members (of an earlier interrupted run) that the commit
        of this complete set will remove; none when this set is itself partial."""
        if self.partial:
            return []
        return [self.out / f"{self.stem}{PARTIAL}{s}" for s in self.suffixes
                if os.path.lexists(self.out / f"{self.stem}{PARTIAL}{s}")]

    def _commit(self) -> None:
        files = [f"{self.target}{s}" for s in self._written]
        remove = [f"{self.target}{s}" for s in self.suffixes if s not in self._written]
        if not self.partial:  # a complete set supersedes the partial one of an interrupted run
            remove += [f"{self.stem}{PARTIAL}{s}" for s in self.suffixes]
        (self._staging / ".manifest").write_text(json.dumps({"run_id": self.run_id, "files": files,
                                                             "remove": remove}))
        commit = self.out / f".{self.stem}.{_COMMIT}"
        with _signals_held():
            _remove(commit)  # (a leftover was rolled forward at __enter__; never two)
            os.rename(self._staging, commit)
            self._staging = None
            _roll_forward(self.out, commit)

    def _abort(self) -> None:
        if self._staging is not None:
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None


def partial_removed_note(name: str, out: Path, gone, what: str = "run") -> str:
    """The note of an earlier ``NAME.partial.*`` set (``gone``: its paths, measured before the
    commit removed them) that a complete ``what`` (run, sweep, tune) of ``name`` replaced."""
    size = sum(_disk_size(p) for p in gone)
    names = ", ".join(p.name + ("/" if p.is_dir() and not p.is_symlink() else "") for p in gone)
    return (f"note: removed {names} ({_size_text(size)}) of an earlier interrupted {name} {what} from {out}: "
            f"this complete {what} replaces {'it' if len(gone) == 1 else 'them'}")


def _disk_size(path: Path) -> int:
    """Bytes of a file, or of the files under a directory (a symlink's own size)."""
    try:
        if path.is_dir() and not path.is_symlink():
            return sum(p.lstat().st_size for p in path.rglob("*") if not p.is_dir() or p.is_symlink())
        return path.lstat().st_size
    except OSError:
        return 0


def _size_text(nbytes: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes} bytes"


def _describe(err: OSError) -> str:
    return err.strerror or type(err).__name__
