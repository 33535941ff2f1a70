"""Browser end to end: rerun's web viewer, served on 127.0.0.1 by formation_mj.sinks.viewer, renders a run.

Needs Debian's chromium (``apt-get install -y chromium``) and the ``playwright`` Python package;
Playwright's own browser downloads are not used (``executable_path=/usr/bin/chromium``).

Calibration of "rendered plotted data, not a blank or loading page" (1280x800 screenshots,
headless chromium with SwiftShader): the loading page has 2 distinct colours; the viewer with no
data (an empty recording, or this module's blueprint with no data) has 93-256 distinct 15-bit
colours and no pixel of the series/agent palette except 56 orange ones (the "Software
rasterizer" notice); with a 4-agent run loaded there are ~1000-1250 distinct colours and
500-1100 pixels of each of six palette colours. The thresholds below sit in between.

The formation view (the default blueprint's top-left panel: x < 40 % of the width, y from the
top bar to half the height) is checked on its own: with this module's blueprint and no data it
has 35 distinct 15-bit colours and no pixel of the agents' four colours; with the 3 s seed run
(four labelled points in a line at the last frame) ~370 colours and 38-51 pixels of each agent's
colour (the shaded points and their labels). Measured on 2 loaded cores, rerun 0.41.0,
Debian chromium with SwiftShader; thresholds: 150 colours, 15 pixels of each agent colour.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

import numpy as np
import pytest

import formation_mj
from formation_mj.sinks import recording, viewer

CHROMIUM = Path("/usr/bin/chromium")
ROOT = Path(__file__).resolve().parent.parent
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
]
MIN_COLOURS = 500          # no data: <= 256
MIN_PALETTE_PIXELS = 150   # no data: 0 (orange: 56)
MIN_PALETTE_COLOURS = 4    # of the palette colours other than the UI's blue
RENDER_TIMEOUT = 240.0     # s; the wasm viewer's first frame takes ~12 s on SwiftShader, idle (a bound, not a wait)
FORMATION_MIN_COLOURS = 150      # no data: 35
FORMATION_MIN_AGENT_PIXELS = 15  # per agent colour; no data: 0


@pytest.fixture(scope="module")
def rrd(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("browser") / "seed.rrd"
    scenario = formation_mj.load_scenario(ROOT / "scenarios" / "seed_ch6_ct.toml", overrides=["duration=3"])
    plant = formation_mj.build_plant(scenario)
    result = formation_mj.run(scenario, plant=plant)
    recording.write_recording(path, scenario, plant, result)
    return path


def _ports(url: str) -> tuple[int, int]:
    """(web port, gRPC proxy port) of a viewer URL."""
    parts = urllib.parse.urlsplit(url)
    data = urllib.parse.urlsplit(urllib.parse.parse_qs(parts.query)["url"][0])
    assert parts.hostname == "127.0.0.1" and data.hostname == "127.0.0.1", url
    assert data.scheme == "rerun+http" and data.path == "/proxy", url
    return parts.port, data.port


def _listeners(port: int) -> list[str]:
    """Local addresses listening on a TCP port (from /proc/net/tcp and tcp6)."""
    found = []
    for name in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            addr, hexport = fields[1].rsplit(":", 1)
            if int(hexport, 16) == port and fields[3] == "0A":  # 0A = LISTEN
                found.append(f"{name}:{addr}")
    return found


def _assert_localhost_only(port: int) -> None:
    listeners = _listeners(port)
    assert listeners, f"nothing listens on port {port}"
    # 0100007F is 127.0.0.1 in /proc/net/tcp's little-endian hex; no tcp6 (:: would be all interfaces).
    assert listeners == ["tcp:0100007F"], listeners


def _image_stats(png: bytes) -> tuple[int, dict]:
    import imageio.v3 as iio

    a = iio.imread(png)[..., :3].astype(int)
    q = a >> 3
    colours = len(np.unique(q[..., 0] << 10 | q[..., 1] << 5 | q[..., 2]))
    palette = {tuple(int(x) for x in c): int((np.abs(a - c).max(-1) < 25).sum()) for c in recording.PALETTE[1:7]}
    return colours, palette


def _formation_stats(png: bytes) -> tuple[int, list[int]]:
    """(distinct 15-bit colours, pixels of each of the 4 agents' colours) in the formation view."""
    import imageio.v3 as iio

    a = iio.imread(png)[..., :3].astype(int)
    H, W = a.shape[:2]
    crop = a[40:H // 2, :int(0.4 * W)]
    q = crop >> 3
    colours = len(np.unique(q[..., 0] << 10 | q[..., 1] << 5 | q[..., 2]))
    return colours, [int((np.abs(crop - c).max(-1) < 25).sum()) for c in recording.PALETTE[:4]]


def _formation_drawn(fstats) -> bool:
    colours, agents = fstats
    return colours >= FORMATION_MIN_COLOURS and min(agents) >= FORMATION_MIN_AGENT_PIXELS


def _rendered(stats) -> bool:
    colours, palette = stats
    return colours >= MIN_COLOURS and sum(v >= MIN_PALETTE_PIXELS for v in palette.values()) >= MIN_PALETTE_COLOURS


def _read_line(proc: subprocess.Popen, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    buf = b""
    fd = proc.stdout.fileno()
    while time.monotonic() < deadline and not buf.endswith(b"\n"):
        if proc.poll() is not None:
            break
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready:
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            buf += chunk
    return buf.decode(errors="replace").strip()


def test_view_missing_file(tmp_path, capsys):
    assert viewer.view(tmp_path / "nope.rrd", web=True, open_browser=False) == 1
    assert "no such recording" in capsys.readouterr().err


def test_view_native_without_display_suggests_web(rrd, monkeypatch, capsys):
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        pytest.skip("a display is available: the native viewer would open a window")
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(var, raising=False)
    capsys.readouterr()
    assert viewer.view(rrd) == 2  # (exit 2, as an invalid argument); rerun itself would fail in winit
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("error: no display") and f"formation-mj view {rrd} --web" in err
    assert "winit" not in err.lower()


def test_start_web_port_in_use(rrd):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(RuntimeError, match="already in use"):
            viewer.start_web(rrd, port=s.getsockname()[1], timeout=300)


def test_start_web_binds_localhost_only(rrd):
    proc, url = viewer.start_web(rrd, port=0)
    try:
        assert url.startswith("http://127.0.0.1:")
        web_port, grpc_port = _ports(url)
        _assert_localhost_only(web_port)
        _assert_localhost_only(grpc_port)
    finally:
        viewer.stop(proc)
    assert proc.poll() is not None


def test_web_viewer_renders_run(rrd, tmp_path):
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: apt-get install -y chromium")
    sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright")

    # The path `formation-mj view --web` takes: view() in its own process, URL on stdout, Ctrl-C to stop.
    port = viewer.free_port()
    code = ("import sys; from formation_mj.sinks.viewer import view; "
            f"sys.exit(view({str(rrd)!r}, web=True, port={port}, open_browser=False))")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            cwd=ROOT)
    try:
        url = _read_line(proc, 300.0)
        assert url.startswith(f"http://127.0.0.1:{port}/?url="), url
        web_port, grpc_port = _ports(url)
        _assert_localhost_only(web_port)
        _assert_localhost_only(grpc_port)

        shot = tmp_path / "viewer.png"
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True,
                                         timeout=180_000)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.goto(url, timeout=180_000, wait_until="load")
                page.wait_for_selector("canvas", timeout=RENDER_TIMEOUT * 1000)
                deadline = time.monotonic() + RENDER_TIMEOUT
                stats, fstats, previous, png = None, None, None, b""
                while time.monotonic() < deadline:
                    png = page.screenshot(timeout=RENDER_TIMEOUT * 1000)
                    stats, fstats = _image_stats(png), _formation_stats(png)
                    # Data arrives progressively: wait for the plots and then one unchanged frame.
                    if _rendered(stats) and _formation_drawn(fstats) and (stats, fstats) == previous:
                        break
                    previous = (stats, fstats)
                    time.sleep(0.5)
                shot.write_bytes(png)
            finally:
                browser.close()
        assert stats is not None and _rendered(stats), f"no plotted data in {shot}: {stats}"
        # the default blueprint's formation view, with the four agents' points in it
        assert _formation_drawn(fstats), f"no formation points in {shot}: {fstats}"

        proc.send_signal(signal.SIGINT)  # Ctrl-C
        assert proc.wait(timeout=120) == 0  # generous: 2 loaded cores
        assert not _listeners(web_port) and not _listeners(grpc_port)
    finally:
        _terminate_tree(proc)


def test_formation_view_without_data_has_no_agent_points(tmp_path):
    """The calibration's other side: the same blueprint with no data fails _formation_drawn."""
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: apt-get install -y chromium")
    sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright")
    import rerun as rr

    path = tmp_path / "empty.rrd"
    rec = rr.RecordingStream(recording.APPLICATION_ID)
    rec.save(str(path))
    z = np.zeros((2, 4, 3), dtype=np.float32)
    rec.send_blueprint(recording._blueprint(False, z, z, np.array([0.0, 1.0]), 1.0, rel=z, rel_des=z, series=[]),
                       make_active=True, make_default=True)
    rec.flush()
    rec.disconnect()
    proc, url = viewer.start_web(path, port=0)
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True,
                                         timeout=30_000)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.goto(url, timeout=30_000, wait_until="load")
                page.wait_for_selector("canvas", timeout=RENDER_TIMEOUT * 1000)
                # wait until the viewer has drawn its panels (the loading page has 2 colours, the
                # empty viewer 90-260), then for two equal frames
                deadline = time.monotonic() + RENDER_TIMEOUT
                previous, fstats, colours = None, None, 0
                while time.monotonic() < deadline:
                    png = page.screenshot(timeout=RENDER_TIMEOUT * 1000)
                    colours, fstats = _image_stats(png)[0], _formation_stats(png)
                    if colours >= 50 and (colours, fstats) == previous:
                        break
                    previous = (colours, fstats)
                    time.sleep(0.5)
            finally:
                browser.close()
    finally:
        viewer.stop(proc)
    assert colours >= 50, f"the viewer did not draw within {RENDER_TIMEOUT} s"
    assert fstats is not None and not _formation_drawn(fstats), fstats
    assert max(fstats[1]) < FORMATION_MIN_AGENT_PIXELS


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _terminate_tree(proc: subprocess.Popen) -> None:
    """Stops the view() process and, if it could not stop it itself, its rerun server (by pid)."""
    if proc.poll() is not None:
        return
    kids = _children(proc.pid)
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    for pid in kids:
        try:
            if b"rerun" in Path(f"/proc/{pid}/cmdline").read_bytes():  # still our server, not a reused pid
                os.kill(pid, signal.SIGKILL)
        except (OSError, ProcessLookupError):
            pass


def test_sigterm_stops_the_web_viewer_and_its_server(rrd):
    """`kill` (SIGTERM) on `formation-mj view --web` stops the rerun server it started too."""
    port = viewer.free_port()
    proc = subprocess.Popen([sys.executable, "-m", "formation_mj", "view", str(rrd), "--web", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env={**os.environ, "BROWSER": "true"})
    try:
        # Bounds are generous (a loaded 2-core machine): each wait ends as soon as its condition holds.
        line = _read_line(proc, 300.0)
        assert line.startswith("http://127.0.0.1:"), line
        web_port, grpc_port = _ports(line.strip())
        assert _listeners(web_port)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (_listeners(web_port) or _listeners(grpc_port)):
            time.sleep(0.2)
        assert not _listeners(web_port) and not _listeners(grpc_port)
    finally:
        if proc.poll() is None:
            _terminate_tree(proc)


def test_view_web_prints_its_one_url_without_rerun_s_info_lines(rrd, tmp_path):
    """The page's 127.0.0.1 URL is the only address shown: rerun's INFO lines (among them a
    ``localhost`` one, a second URL a new user did not know which to take) are left out."""
    port = viewer.free_port()
    err = tmp_path / "stderr.txt"
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
    with err.open("w") as stderr:
        proc = subprocess.Popen([sys.executable, "-m", "formation_mj", "view", str(rrd), "--web", "--port", str(port)],
                                stdout=subprocess.PIPE, stderr=stderr, text=True, env={**env, "BROWSER": "true"})
        try:
            line = _read_line(proc, 300.0)  # (a generous bound: it returns as soon as the URL is printed)
            assert line.startswith("http://127.0.0.1:"), line
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                _terminate_tree(proc)
    text = err.read_text()
    assert "INFO" not in text and "localhost" not in text, text
