"""Opening a recording in Rerun's viewer: native, or the web viewer served on 127.0.0.1 only.

Both go through the ``rerun`` CLI binary shipped with rerun-sdk (``rerun_cli/rerun``; the
``rerun`` console script is a Python wrapper that runs it as a child process, so the binary is
started directly: one process to stop).

Web. ``rerun --web-viewer --bind 127.0.0.1 --web-viewer-port PORT --port GRPC FILE`` (rerun
0.41) loads the file into a gRPC message proxy on ``127.0.0.1:GRPC`` and serves the web viewer's
files over HTTP on ``127.0.0.1:PORT``; ``--bind`` applies to both listeners (rerun's default is
0.0.0.0). The page to open is ``http://127.0.0.1:PORT/?url=rerun+http://127.0.0.1:GRPC/proxy``
(the ``url`` query parameter, URL-encoded, tells the viewer where its data is). With
``--web-viewer`` rerun also opens that page itself through ``$BROWSER``; the server is started
with ``BROWSER=true`` (a no-op) and :func:`view` opens the URL with :mod:`webbrowser` only when
asked.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
import webbrowser
from pathlib import Path

HOST = "127.0.0.1"


def rerun_executable() -> str:
    """The ``rerun`` CLI binary: ``$RERUN_CLI_PATH``, rerun-sdk's bundled binary, or ``rerun`` on PATH."""
    env = os.environ.get("RERUN_CLI_PATH")
    if env:
        return env
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).resolve().parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found:
        return found
    raise FileNotFoundError("the rerun CLI was not found (install rerun-sdk)")


def free_port(host: str = HOST) -> int:
    """A TCP port that is free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def web_url(web_port: int, grpc_port: int) -> str:
    """The page that opens the web viewer on the proxy's data."""
    data = f"rerun+http://{HOST}:{grpc_port}/proxy"
    return f"http://{HOST}:{web_port}/?url={urllib.parse.quote(data, safe='')}"


def _port_open(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((HOST, port)) == 0


def _memory_limit(path: Path) -> str:
    # The proxy drops the oldest data past its memory limit (default 1 GiB): keep the whole file.
    size_mib = path.stat().st_size / 2**20
    return f"{max(1024, int(3 * size_mib) + 256)}MiB"


def start_web(path, *, port: int = 9090, grpc_port: int | None = None, timeout: float = 60.0,
              quiet: bool = True) -> tuple[subprocess.Popen, str]:
    """Starts rerun's web viewer for ``path`` on 127.0.0.1 and waits until both ports listen.

    Args:
        path: the ``.rrd`` file.
        port: the HTTP port of the web viewer (0: a free one).
        grpc_port: the port of the data proxy (None/0: a free one).
        timeout: seconds to wait for the server.
        quiet: discard the server's log (else it goes to this process's stderr).

    Returns:
        (process, url): the server process (stop it with :func:`stop`) and the page to open.

    Raises:
        FileNotFoundError: no such file or no rerun CLI.
        RuntimeError: a port is already in use, or the server exited or did not listen within ``timeout``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such recording")
    port = port or free_port()
    grpc_port = grpc_port or free_port()
    if grpc_port == port:
        grpc_port = free_port()
    for p in (port, grpc_port):  # else another server's answer there would pass for rerun's
        if _port_open(p):
            raise RuntimeError(f"{HOST}:{p} is already in use (choose another --port)")
    cmd = [rerun_executable(), "--web-viewer", "--bind", HOST, "--web-viewer-port", str(port),
           "--port", str(grpc_port), "--server-memory-limit", _memory_limit(path), str(path)]
    env = dict(os.environ)
    # rerun would open a browser tab itself (webbrowser-style, via $BROWSER / xdg-open); the
    # caller decides, so point it at a no-op.
    env["BROWSER"] = "true"
    # Its INFO lines (a ``localhost`` address among them, beside the 127.0.0.1 page this prints)
    # are left out; warnings and errors still show (unless the user set RUST_LOG).
    env.setdefault("RUST_LOG", "warn")
    out = subprocess.DEVNULL if quiet else None
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=out, env=env,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"rerun exited with code {proc.returncode} before serving {path}")
            if _port_open(port) and _port_open(grpc_port):
                return proc, web_url(port, grpc_port)
            time.sleep(0.1)
        raise RuntimeError(f"rerun did not listen on {HOST}:{port} / {HOST}:{grpc_port} within {timeout} s")
    except BaseException:  # including KeyboardInterrupt: never leave the server behind
        stop(proc)
        raise


def stop(proc: subprocess.Popen, timeout: float = 5.0) -> int:
    """Stops a server started by :func:`start_web` (SIGTERM, then SIGKILL); returns its exit code."""
    if proc.poll() is None:
        try:
            proc.send_signal(signal.SIGTERM)
            return proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()


def view(path, *, web: bool = False, port: int = 9090, open_browser: bool = True) -> int:
    """Opens a recording in Rerun's viewer and blocks until it is closed or interrupted.

    Args:
        path: the ``.rrd`` file.
        web: serve the web viewer on 127.0.0.1 (print its URL) instead of the native viewer.
        port: the web viewer's HTTP port.
        open_browser: with ``web``, also open the URL in the default browser.

    Returns:
        An exit code: the native viewer's (2 when there is no display to open it on), 0 after Ctrl-C on
        the serving web viewer, 1 when the file or server fails, 130 when interrupted otherwise
        (the native viewer, or the web server while starting).
    """
    path = Path(path)
    if not path.is_file():
        print(f"error: {path}: no such recording", file=sys.stderr)
        return 1
    with _terminate_as_interrupt():
        return _view(path, web=web, port=port, open_browser=open_browser)


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM and SIGHUP (``kill``, ``timeout``, a closed terminal) stop the viewer the way
    Ctrl-C does, so the server it started is always stopped too."""
    from ..outputs import raise_interrupt, signals_handled

    with signals_handled((signal.SIGTERM, signal.SIGHUP), raise_interrupt):
        yield


def no_display() -> bool:
    """True where the native viewer cannot open a window: Linux (and other X11/Wayland systems)
    with neither ``DISPLAY`` nor ``WAYLAND_DISPLAY`` set. rerun's windowing library (winit)
    would fail with a multi-line error; the caller says what to do instead."""
    if sys.platform.startswith(("win", "darwin")):
        return False
    return not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _view(path: Path, *, web: bool, port: int, open_browser: bool) -> int:
    if not web:
        if no_display():
            print(f"error: no display for the native viewer (DISPLAY and WAYLAND_DISPLAY are unset): "
                  f"serve it to a browser with: formation-mj view {path} --web", file=sys.stderr)
            return 2  # (as an invalid argument: this machine needs --web)
        try:
            # The native viewer also runs a gRPC server (port 9876 by default): bind it to
            # localhost too.
            proc = subprocess.Popen([rerun_executable(), "--bind", HOST, str(path)])
        except FileNotFoundError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        try:
            return proc.wait()
        except KeyboardInterrupt:
            stop(proc)
            return 130
    try:
        proc, url = start_web(path, port=port, quiet=False)
    except (RuntimeError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    try:
        print(url, flush=True)
        if open_browser:
            webbrowser.open(url)
        code = proc.wait()
        return code
    except KeyboardInterrupt:
        stop(proc)
        return 0
    finally:
        if proc.poll() is None:
            stop(proc)


NOT_RRD = "not a Rerun recording (it does not start with rerun's RRD header; `formation-mj run` writes NAME.rrd)"


def _verify_failure(output: str, code: int) -> str:
    """What ``rerun rrd verify``'s failure means, in one line: a file without the RRD header is
    not a recording at all; otherwise its first error, each part of rerun's chained message once."""
    if "Not an RRD file" in output:
        return NOT_RRD
    lines = [ln.strip() for ln in output.splitlines() if ln.strip() and "Verification failed" not in ln]
    why = next((ln for ln in lines if "rror" in ln), lines[0] if lines else f"exit {code}")
    why = re.sub(r'^"[^"]*":\s*', "", why)  # (the file's name, which the line already starts with)
    parts = []
    for part in why.split(": "):  # rerun repeats the cause in its error chain
        if part and not any(part in p or p.startswith(part) for p in parts):
            parts.append(part)
    why = ": ".join(parts)
    return f"not a readable Rerun recording ({why if len(why) <= 200 else why[:197] + '...'})"


def check_recording(path, timeout: float = 300.0) -> None:
    """Raises FormationError (exit 2) unless ``path`` is a complete Rerun recording.

    ``rerun rrd verify`` (the CLI's own reader) decodes the whole file: a text file named
    ``.rrd`` or a truncated recording fails it, and is then not served."""
    from ..errors import FormationError

    try:
        proc = subprocess.run([rerun_executable(), "rrd", "verify", str(path)], stdin=subprocess.DEVNULL,
                              capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError as exc:
        raise FormationError(str(exc)) from None
    except subprocess.TimeoutExpired:
        raise FormationError(f"{path}: rerun rrd verify did not finish within {timeout:g} s") from None
    if proc.returncode != 0:
        raise FormationError(f"{path}: {_verify_failure(proc.stderr + proc.stdout, proc.returncode)}")
    # `rrd verify` accepts a stream cut between two messages. A recording written to its end
    # closes with a footer; which bytes that is, is the SDK's business, so it is learnt at run
    # time from a recording this rerun writes, and checked only when one is found.
    head, tail = _probe_magic()
    with open(path, "rb") as f:
        start = f.read(len(head or b""))
        f.seek(max(0, os.fstat(f.fileno()).st_size - 64))
        end = f.read()
    if head is not None and start != head:  # (`rrd verify` passes a file shorter than its header)
        raise FormationError(f"{path}: {NOT_RRD}")
    if tail is None:
        print("warning: this rerun-sdk writes no recognisable footer; a truncated recording cannot be told "
              "from a complete one", file=sys.stderr)
        return
    if tail not in end:
        raise FormationError(f"{path}: not a complete Rerun recording (it ends without the footer every "
                             "finished recording has: truncated?)")


_FOOTER = []


def _probe_magic() -> tuple:
    """(head, tail): the first 4 bytes and 8 of the last 12 (the footer's magic, before its
    version) of a tiny recording written by the installed rerun-sdk, each None unless ASCII
    upper-case letters and digits (0.41: ``RRF2`` and ``RRF2FOOT``). Cached per process."""
    if _FOOTER:
        return _FOOTER[0]
    import tempfile

    import rerun as rr

    with tempfile.TemporaryDirectory(prefix="formation_mj_rrd_") as tmp:
        probe = Path(tmp) / "probe.rrd"
        rec = rr.RecordingStream("formation_mj_probe")
        rec.save(str(probe))
        rec.log("x", rr.Scalars(1.0))
        rec.flush()
        rec.disconnect()
        data = probe.read_bytes()
    head, tail = data[:4], data[-12:-4]
    value = tuple(b if len(b) == k and b.isalnum() and b.isupper() else None for b, k in ((head, 4), (tail, 8)))
    _FOOTER.append(value)
    return value
