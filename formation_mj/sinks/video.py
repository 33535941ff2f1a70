"""Headless MP4 video of a run, rendered offscreen with MuJoCo and encoded with imageio-ffmpeg.

Nothing here touches OpenGL at import time: the GL backend is resolved, imported and its
context created inside :func:`write_video` only, so runs that do not ask for video pay nothing.

GL backend. ``MUJOCO_GL`` picks it (``egl`` when unset or empty; ``osmesa``, ``glfw``, ... are
respected). MuJoCo's Python package chooses its backend once, when ``import mujoco`` runs; if
that choice differs from the one in effect when :func:`write_video` is called (typically:
``MUJOCO_GL`` was unset when mujoco was imported, so mujoco chose GLFW, which needs a display),
the requested backend's ``GLContext`` is used for this renderer only. When no context can be
made, :class:`VideoError` says so in one line.

Size. The configured ``output.width`` x ``output.height``; an odd side is rounded up to even
(H.264's 4:2:0 chroma needs even sides), so no other resizing or padding ever happens.

Frames. Exactly ``round(duration * fps)`` frames; frame j shows time j / fps, with the joint
positions interpolated linearly between the two recorded step-boundary rows around it (no
re-simulation). If the run diverged and stopped early, frames after its last row hold that row.

Camera. A free camera (azimuth 90°, so +x points right and +y away from the viewer; elevation
-60°) whose lookat follows the centroid of the agents' geoms and body origins and whose
distance is the smallest that projects every one of them (a geom's centre widened by its
bounding radius, with a 10% margin) inside the image. The lookat is smoothed with a zero-phase
Gaussian over the whole run; the distance is a running maximum over ±``_SMOOTH_S`` seconds,
then Gaussian-smoothed over the same window, so it never drops below the distance the frame
needs while still moving smoothly.

Group frame. With ``output.video_frame = "group"`` (``run --video-frame group``) the camera is
fixed in the group's frame instead: its lookat is the agents' centroid at every frame (not
smoothed), its distance one value for the whole run (the largest the formation needs), and it
looks down at -72°; the ground grid then moves under a still group, and the trails show each
agent's motion relative to the centroid, so the formation's changes are what moves.

Overlays. Every frame carries the time (``t = 12.40 s`` and the scenario's name, top left,
drawn with Pillow), the desired positions (discs of RGBA orange, rendered yellow by the scene's
lights, under the agents' root bodies at q^d = q - S^-1 e, from :func:`formation_mj.maths.shape.desired_q`, interpolated as q is) and a short trail
behind each agent (:data:`TRAIL_S` seconds, within the scene's geom budget: see
:func:`trail_layout`). The camera keeps the desired positions in view too.

Look. The builder's floor is tinted mid-grey in the scene (its light grey renders white under
the builder's lights) and a ground grid of decor lines is drawn on it, so light and dark agents
both stand out and the group's motion shows while the camera follows it. The model is not
changed (its offscreen buffer size is raised only while the renderer is created).

Threads. The backend substitution swaps ``mujoco.rendering.classic.gl_context.GLContext`` for
the duration of the ``Renderer`` constructor; do not create renderers concurrently from other
threads while :func:`write_video` starts.
"""

from __future__ import annotations

import importlib
import math
import os
import platform
import warnings

import numpy as np

from ..errors import FormationError

ELEVATION = -60.0  # degrees; negative looks down
GROUP_ELEVATION = -72.0  # the group-frame video looks steeply down (straight down, the floor glares)
TRAIL_S = 2.0  # seconds of path behind each agent
_TRAIL_POINTS = 24  # per agent, at most
_TRAIL_SEGMENTS = 3000  # in all, at most (the scene holds 10 000 geoms)
_TRAIL_RGBA = (0.08, 0.08, 0.12, 0.9)
_DESIRED_RGBA = (1.0, 0.55, 0.1, 0.85)
AZIMUTH = 90.0  # degrees; 90 looks along +y
_MARGIN = 1.1  # framing margin on the group's extent in the image
_SMOOTH_S = 1.0  # camera smoothing window (s), each side
_FLOOR_RGBA = (0.42, 0.44, 0.47, 1.0)  # rendered mid-grey under the builder's lights
_GRID_RGBA = (0.30, 0.32, 0.35, 1.0)
_GRID_LINES_MAX = 30  # per axis; the grid spacing doubles to keep within this
_DISABLED = ("disable", "disabled", "off", "false", "0")
_GLFW_ALIASES = ("enable", "enabled", "on", "true", "1", "glfw", "glx", "wgl")


class VideoError(FormationError):
    """A video that cannot be rendered or written (no OpenGL context, ffmpeg failure)."""


def frame_times(duration: float, fps: int) -> np.ndarray:
    """The times of the video's frames: j / fps for j < round(duration * fps)."""
    return np.arange(int(round(duration * fps))) / float(fps)


def video_size(width: int, height: int) -> tuple[int, int]:
    """The encoded frame size: the configured one, rounded up to even (H.264 yuv420p)."""
    return int(width) + int(width) % 2, int(height) + int(height) % 2


def sample_positions(t: np.ndarray, q: np.ndarray, times: np.ndarray) -> np.ndarray:
    """q (N, ...) recorded at t (N,), linearly interpolated at ``times`` (held past the ends)."""
    t = np.asarray(t, dtype=float)
    flat = np.asarray(q, dtype=float).reshape(len(t), -1)
    if len(t) == 1:
        return np.repeat(flat, len(times), axis=0).reshape((len(times),) + q.shape[1:])
    idx = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 2)
    span = t[idx + 1] - t[idx]
    w = np.clip((times - t[idx]) / np.where(span > 0, span, 1.0), 0.0, 1.0)[:, None]
    out = flat[idx] * (1.0 - w) + flat[idx + 1] * w
    return out.reshape((len(times),) + q.shape[1:])


def write_video(path, scenario, plant, result, *, progress=None) -> int:
    """Renders ``result`` to an H.264 MP4 at ``path`` (written exactly there).

    Args:
        path: the output file (any name; the container is MP4 regardless of the suffix).
        scenario: the run's scenario; uses ``duration`` and ``output.fps/width/height``.
        plant: the :class:`~formation_mj.simulation.runner.Plant` the run used.
        result: the run's :class:`~formation_mj.simulation.sim.Result`.
        progress: None, or ``progress(k, n)`` called after each of the n frames is written (k = 1..n),
            as the simulation's progress callback is called with steps; it does not change the frames.

    Returns:
        The number of frames written, ``round(scenario.duration * scenario.output.fps)``.

    Raises:
        VideoError: no OpenGL context can be made, or ffmpeg fails.
    """
    import mujoco  # already imported by formation_mj; kept local for clarity

    out = scenario.output
    fps = int(out.fps)
    width, height = video_size(out.width, out.height)
    model, layout = plant.model, plant.layout
    times = frame_times(scenario.duration, fps)
    nframes = len(times)
    if nframes == 0:
        raise VideoError(f"cannot write video {path}: duration x fps = "
                         f"{scenario.duration} x {fps} rounds to no frames")
    Q = sample_positions(result.t, result.q, times).reshape(nframes, -1)
    Qd = _desired_frames(scenario, plant, result, times).reshape(nframes, -1)
    qadr = layout.qpos_adr.ravel()

    # What the camera keeps in view: every agent geom (centre, bounding radius), body origin and
    # desired position (the agents' root bodies at q^d).
    data = mujoco.MjData(model)
    geoms = np.concatenate([np.asarray(g, dtype=int) for g in layout.geom_ids])
    bodies = np.asarray(layout.body_ids, dtype=int).ravel()
    roots = np.array([b[0] for b in layout.body_ids], dtype=int)
    n = len(roots)
    radii = np.concatenate([model.geom_rbound[geoms], np.zeros(len(bodies) + n)])
    centres = np.empty((nframes, len(radii), 3))
    root_pos = np.empty((nframes, n, 3))
    for j in range(nframes):
        data.qpos[qadr] = Qd[j]
        mujoco.mj_kinematics(model, data)
        centres[j, len(geoms) + len(bodies):] = data.xpos[roots]
        data.qpos[qadr] = Q[j]
        mujoco.mj_kinematics(model, data)
        centres[j, :len(geoms)] = data.geom_xpos[geoms]
        centres[j, len(geoms):len(geoms) + len(bodies)] = data.xpos[bodies]
        root_pos[j] = data.xpos[roots]
    desired_pos = centres[:, len(geoms) + len(bodies):]
    group = out.video_frame == "group"
    if group:  # trails of the motion relative to the group: each path as seen from the centroid
        centroid = root_pos.mean(axis=1, keepdims=True)
        trail_pos = root_pos - centroid
    else:
        centroid, trail_pos = None, root_pos
    elevation = GROUP_ELEVATION if group else ELEVATION
    camera_fn = group_camera_path if group else camera_path
    lookat, distance = camera_fn(centres, radii, fps=fps, fovy=float(model.vis.global_.fovy),
                                 aspect=width / height, azimuth=AZIMUTH, elevation=elevation)
    spacing = _grid_spacing(float(np.median(distance)))
    marker = float(max(np.median(model.geom_rbound[geoms]), 1e-3)) * 1.15
    trail_frames, trail_stride = trail_layout(fps, n)
    label = f"{scenario.name}{'  (group frame)' if group else ''}"

    renderer = _make_renderer(mujoco, model, height, width)
    writer = None
    try:
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.azimuth = AZIMUTH
        camera.elevation = elevation
        option = scene_option(mujoco)
        frame = np.empty((height, width, 3), dtype=np.uint8)
        floor = _floor_geom(mujoco, model)
        writer = _open_writer(path, fps)
        for j in range(nframes):
            data.qpos[qadr] = Q[j]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            camera.lookat[:] = lookat[j]
            camera.distance = distance[j]
            renderer.update_scene(data, camera, option)
            _tint_floor(mujoco, renderer.scene, floor)
            _add_grid(mujoco, renderer.scene, lookat[j], distance[j], spacing)
            trail = trail_pos if centroid is None else trail_pos + centroid[j]
            _add_trails(mujoco, renderer.scene, trail, j, trail_frames, trail_stride, marker)
            _add_desired(mujoco, renderer.scene, desired_pos[j], marker)
            renderer.render(out=frame)
            stamp_time(frame, times[j], label)
            try:
                writer.append_data(frame)
            except (OSError, RuntimeError) as exc:
                raise VideoError(f"cannot write video {path}: ffmpeg failed: {_line(exc)}") from None
            if progress is not None:
                progress(j + 1, nframes)
        w, writer = writer, None
        try:
            w.close()
        except (OSError, RuntimeError) as exc:
            raise VideoError(f"cannot write video {path}: ffmpeg failed: {_line(exc)}") from None
    finally:
        if writer is not None:
            try:
                writer.close()
            except Exception:  # already failing; the first error is the one to report
                pass
        renderer.close()
    return nframes


def _desired_frames(scenario, plant, result, times: np.ndarray) -> np.ndarray:
    """q^d (F, n, m) at the frame times: computed at the recorded rows around each frame time
    (:func:`formation_mj.maths.shape.desired_q`) and interpolated as q is."""
    from ..maths.shape import desired_q

    t = np.asarray(result.t, dtype=float)
    if len(t) == 1:
        return np.repeat(desired_q(scenario, plant, result, np.array([0])), len(times), axis=0)
    idx = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 2)
    rows = np.unique(np.concatenate([idx, idx + 1]))
    return sample_positions(t[rows], desired_q(scenario, plant, result, rows), times)


def group_camera_path(centres: np.ndarray, radii: np.ndarray, *, fps: float, fovy: float = 45.0,
                      aspect: float = 4 / 3, azimuth: float = AZIMUTH, elevation: float = GROUP_ELEVATION,
                      margin: float = _MARGIN, smooth_s: float = _SMOOTH_S):
    """A camera fixed in the group's frame: the lookat is the centroid at every frame (not
    smoothed, so the group stays still in the image and the ground grid moves under it) and the
    distance is one value for the whole run, the largest :func:`camera_path` needs."""
    lookat = centres.mean(axis=1)
    _, need = camera_path(centres - lookat[:, None, :], radii, fps=fps, fovy=fovy, aspect=aspect,
                          azimuth=azimuth, elevation=elevation, margin=margin, smooth_s=smooth_s)
    return lookat, np.full(len(centres), float(need.max()) if len(need) else 1.0)


def trail_layout(fps: float, n: int) -> tuple[int, int]:
    """(frames a trail spans, stride between its points): :data:`TRAIL_S` seconds, at most
    :data:`_TRAIL_POINTS` points per agent and :data:`_TRAIL_SEGMENTS` segments in all (the
    scene's geom budget); (0, 1) when not even two points per agent fit."""
    frames = max(1, int(round(TRAIL_S * fps)))
    per_agent = min(_TRAIL_POINTS, _TRAIL_SEGMENTS // max(n, 1))
    if per_agent < 2:
        return 0, 1
    return frames, max(1, math.ceil(frames / per_agent))


def camera_path(centres: np.ndarray, radii: np.ndarray, *, fps: float, fovy: float = 45.0,
                aspect: float = 4 / 3, azimuth: float = AZIMUTH, elevation: float = ELEVATION,
                margin: float = _MARGIN, smooth_s: float = _SMOOTH_S):
    """The camera's lookat (F, 3) and distance (F,) for geom centres (F, G, 3) and radii (G,).

    The lookat is the Gaussian-smoothed centroid of the geom centres. The distance at frame j
    is the smallest one at which every geom (its centre widened by its bounding radius, offsets
    from the lookat times ``margin``) projects inside both fields of view of a camera at that
    azimuth and elevation; it is then replaced by its running maximum over ±``smooth_s``
    seconds and smoothed over the same window with weights that sum to one, so it never falls
    below what frame j needs.
    """
    F = len(centres)
    w = max(1, int(round(smooth_s * fps)))
    lookat = _gaussian(centres.mean(axis=1), w)
    az, el = math.radians(azimuth), math.radians(elevation)
    forward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.array([math.sin(az), -math.cos(az), 0.0])
    up = np.cross(right, forward)
    tan_v = math.tan(math.radians(fovy) / 2)
    tan_h = aspect * tan_v
    rel = centres - lookat[:, None, :]
    depth = rel @ forward - radii  # nearest point of each geom along the view axis
    need_h = margin * (np.abs(rel @ right) + radii) / tan_h - depth
    need_v = margin * (np.abs(rel @ up) + radii) / tan_v - depth
    floor = margin * 3.0 * float(radii.max(initial=0.1)) / min(tan_h, tan_v)
    need = np.maximum(np.maximum(need_h, need_v).max(axis=1), floor)
    if F > 1:
        padded = np.pad(need, w, mode="edge")
        windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1)
        need = _gaussian(windows.max(axis=1), w)
    return lookat, need


def _gaussian(x: np.ndarray, w: int) -> np.ndarray:
    """Zero-phase Gaussian smoothing along axis 0, sigma = w/2, truncated at ±w, edge-padded."""
    x = np.asarray(x, dtype=float)
    if len(x) < 2:
        return x.copy()
    k = np.exp(-0.5 * (np.arange(-w, w + 1) / (w / 2.0)) ** 2)
    k /= k.sum()
    pad = [(w, w)] + [(0, 0)] * (x.ndim - 1)
    windows = np.lib.stride_tricks.sliding_window_view(np.pad(x, pad, mode="edge"), 2 * w + 1, axis=0)
    return windows @ k


def _grid_spacing(distance: float) -> float:
    """A 1-2-5 spacing giving about a dozen grid lines across the view."""
    raw = max(distance / 6.0, 1e-3)
    base = 10.0 ** math.floor(math.log10(raw))
    for f in (1.0, 2.0, 5.0, 10.0):
        if base * f >= raw:
            return base * f
    return base * 10.0


def scene_option(mujoco):
    """The frames' visual options: MuJoCo's default geom groups (0-2: a published robot's visual
    geoms; group 3, its collision meshes, stays hidden) and the builder's floor."""
    from ..model.builder import FLOOR_GROUP

    option = mujoco.MjvOption()
    option.geomgroup[FLOOR_GROUP] = 1
    return option


def _floor_geom(mujoco, model) -> int:
    """The builder's floor plane (-1 if there is none)."""
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")


def _tint_floor(mujoco, scene, floor: int) -> None:
    """Darkens the floor in the scene (the builder's light grey renders white) for contrast."""
    if floor < 0:
        return
    geom = int(mujoco.mjtObj.mjOBJ_GEOM)
    for k in range(scene.ngeom):  # the floor is the model's first geom, so this stops at once
        g = scene.geoms[k]
        if g.objtype == geom and g.objid == floor:
            g.rgba[:] = _FLOOR_RGBA
            return


_ZERO3 = np.zeros(3)
_EYE9 = np.eye(3).ravel()


def _add_trails(mujoco, scene, root_pos, j, frames, stride, width) -> None:
    """Each agent's path over the last ``frames`` frames, as line segments (decor)."""
    if frames <= 0 or j == 0:
        return
    k = np.arange(j, max(0, j - frames) - 1, -stride)[::-1]
    if k[0] != max(0, j - frames):
        k = np.concatenate([[max(0, j - frames)], k])
    if len(k) < 2:
        return
    line = mujoco.mjtGeom.mjGEOM_LINE
    decor = mujoco.mjtCatBit.mjCAT_DECOR
    rgba = np.asarray(_TRAIL_RGBA, dtype=np.float32)
    lift = np.array([0.0, 0.0, 0.02 * width])
    for i in range(root_pos.shape[1]):
        pts = root_pos[k, i] + lift
        for a, b in zip(pts[:-1], pts[1:]):
            if scene.ngeom >= scene.maxgeom:
                return
            g = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(g, line, _ZERO3, _ZERO3, _EYE9, rgba)
            mujoco.mjv_connector(g, line, 2.5, a, b)
            g.category = decor
            scene.ngeom += 1


def _add_desired(mujoco, scene, points, radius) -> None:
    """The desired positions: flat discs (RGBA orange, yellow as lit), wider than the agents, just below each desired
    root position (an agent on target sits on its disc and stays visible above it)."""
    disc = mujoco.mjtGeom.mjGEOM_CYLINDER
    rgba = np.asarray(_DESIRED_RGBA, dtype=np.float32)
    size = np.array([1.6 * radius, 0.04 * radius, 0.0])
    drop = np.array([0.0, 0.0, 0.9 * radius])
    for p in points:
        if scene.ngeom >= scene.maxgeom:
            return
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, disc, size, np.asarray(p, dtype=np.float64) - drop, _EYE9, rgba)
        g.category = mujoco.mjtCatBit.mjCAT_DECOR
        scene.ngeom += 1


def stamp_time(frame: np.ndarray, t: float, label: str = "") -> None:
    """Writes ``t = 12.40 s`` (and a label) in the frame's top-left corner, white on a dark box."""
    from PIL import Image, ImageDraw, ImageFont

    h = frame.shape[0]
    size = max(10, int(round(h / 24)))
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: a fixed bitmap font
        font = ImageFont.load_default()
    text = f"t = {t:6.2f} s" + (f"   {label}" if label else "")
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    x0, y0, x1, y1 = draw.textbbox((0, 0), text, font=font)
    pad = max(3, size // 3)
    draw.rectangle((0, 0, x1 - x0 + 2 * pad, y1 + 2 * pad), fill=(20, 20, 24))
    draw.text((pad - x0, pad), text, fill=(255, 255, 255), font=font)
    frame[:] = np.asarray(img)


def _add_grid(mujoco, scene, centre, distance, spacing) -> None:
    """Ground-grid lines within 1.1 x distance of ``centre`` (what the camera sees), as decor."""
    half = 1.1 * distance
    while 2 * half / spacing + 2 > _GRID_LINES_MAX:
        spacing *= 2.0
    xs, ys = (spacing * np.arange(math.floor((c - half) / spacing), math.ceil((c + half) / spacing) + 1)
              for c in centre[:2])
    z = 0.002 * distance
    rgba = np.asarray(_GRID_RGBA, dtype=np.float32)
    line = mujoco.mjtGeom.mjGEOM_LINE
    decor = mujoco.mjtCatBit.mjCAT_DECOR
    ends = [((x, ys[0], z), (x, ys[-1], z)) for x in xs] + [((xs[0], y, z), (xs[-1], y, z)) for y in ys]
    for a, b in ends:
        if scene.ngeom >= scene.maxgeom:
            return
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, line, _ZERO3, _ZERO3, _EYE9, rgba)
        mujoco.mjv_connector(g, line, 1.5, np.array(a), np.array(b))
        g.category = decor
        scene.ngeom += 1


def _gl_backend() -> str:
    """The requested backend: ``MUJOCO_GL``, set to ``egl`` when unset or empty (an invalid
    value, which mujoco would not import with, was set aside by :mod:`formation_mj._gl`)."""
    from .. import _gl

    if _gl.INVALID is not None:
        return _gl.INVALID.strip().lower()
    if not os.environ.get("MUJOCO_GL", "").strip():
        os.environ["MUJOCO_GL"] = "egl"
    return os.environ["MUJOCO_GL"].strip().lower()


def _no_gl(backend: str, reason: str) -> VideoError:
    return VideoError(f"cannot render video: no OpenGL context (MUJOCO_GL={backend}): {reason}; "
                      f"install libegl1 / run with MUJOCO_GL=osmesa")


def _line(exc) -> str:
    """The first line of an exception's (or warning's) message, without a final period."""
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0].rstrip(".")


def _context_class(backend: str):
    """The GLContext class for ``backend`` (None: the caller made a context current)."""
    if backend in _DISABLED:
        return None
    system = platform.system()
    if backend == "egl" and system == "Linux":
        module = "mujoco.egl"
    elif backend == "osmesa" and system == "Linux":
        module = "mujoco.osmesa"
    elif backend == "cgl" and system == "Darwin":
        module = "mujoco.cgl"
    elif backend in _GLFW_ALIASES:
        module = "mujoco.glfw"
    else:
        raise _no_gl(backend, "not a valid MUJOCO_GL value on " + system)
    try:
        return importlib.import_module(module).GLContext
    except Exception as exc:  # ImportError, AttributeError (PyOpenGL), OSError, ...
        hint = " (is libosmesa6 installed?)" if backend == "osmesa" else ""
        raise _no_gl(backend, f"cannot load the {backend} backend{hint}: {_line(exc)}") from None


def check_gl() -> None:
    """Fails fast, before a run, with :class:`VideoError` when no GL context can be made."""
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    _make_renderer(mujoco, model, 16, 16).close()


def _make_renderer(mujoco, model, height: int, width: int):
    """One ``mujoco.Renderer`` with the requested backend's context; the caller closes it."""
    backend = _gl_backend()
    cls = _context_class(backend)
    try:
        from mujoco.rendering.classic import gl_context
    except Exception as exc:
        raise _no_gl(backend, f"mujoco's renderer is unavailable: {_line(exc)}") from None
    glob = model.vis.global_
    old_size = (glob.offwidth, glob.offheight)
    glob.offwidth = max(glob.offwidth, width)
    glob.offheight = max(glob.offheight, height)
    swap = getattr(gl_context, "GLContext", None) is not cls
    previous = getattr(gl_context, "GLContext", None)
    try:
        if swap:
            gl_context.GLContext = cls
        with warnings.catch_warnings(record=True) as caught:  # e.g. GLFW's "DISPLAY is missing"
            warnings.simplefilter("always")
            try:
                return mujoco.Renderer(model, height, width)
            except Exception as exc:  # the backend's errors: ImportError, RuntimeError, FatalError
                notes = [_line(w.message) for w in caught]
                raise _no_gl(backend, "; ".join(notes[:1] + [_line(exc)])) from None
    finally:
        if swap:
            gl_context.GLContext = previous
        glob.offwidth, glob.offheight = old_size


def _open_writer(path, fps: int):
    import imageio.v2 as imageio

    try:
        return imageio.get_writer(
            os.fspath(path), format="FFMPEG", mode="I", fps=fps, codec="libx264",
            pixelformat="yuv420p", quality=None, bitrate=None, macro_block_size=1,
            ffmpeg_log_level="error", output_params=["-crf", "20", "-preset", "veryfast"],
        )
    except (OSError, RuntimeError) as exc:
        raise VideoError(f"cannot write video {path}: {_line(exc)}") from None
