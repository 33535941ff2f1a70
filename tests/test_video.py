"""Headless MP4 video: frame count, size, content, camera framing and the no-OpenGL error."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap

import imageio.v3 as iio
import numpy as np
import pytest

import formation_mj
from formation_mj.errors import FormationError
from formation_mj.sinks.video import (
    AZIMUTH, ELEVATION, GROUP_ELEVATION, VideoError, camera_path, frame_times, group_camera_path, sample_positions,
    trail_layout, video_size, write_video,
)

from conftest import ROOT, seed

SEED_FILE = ROOT / "scenarios" / "seed_ch6_ct.toml"


def _agent_mask(frame: np.ndarray) -> np.ndarray:
    """Pixels of the point masses' blue (0.2, 0.5, 0.9); the floor and grid are grey/white."""
    f = frame.astype(int)
    return (f[..., 2] - f[..., 0] > 60) & (f[..., 2] > 90)


@pytest.fixture(scope="module")
def short_video(tmp_path_factory):
    scenario = formation_mj.load_scenario(SEED_FILE, overrides=["duration=2", "output.fps=10"])
    plant = formation_mj.build_plant(scenario)
    result = formation_mj.run(scenario, plant=plant)
    path = tmp_path_factory.mktemp("video") / "run.mp4"
    frames = write_video(path, scenario, plant, result)
    return scenario, path, frames


def test_short_run_video_frames_size_and_content(short_video):
    scenario, path, written = short_video
    assert scenario.output.fps == 10
    expected = round(scenario.duration * scenario.output.fps)
    assert written == expected == 20
    frames = np.stack(list(iio.imiter(path)))
    assert frames.shape == (expected, scenario.output.height, scenario.output.width, 3)
    assert frames.dtype == np.uint8
    # not blank, and the agents move (line formation forms from the initial cluster)
    assert frames[0].std() > 5 and frames[-1].std() > 5
    assert np.abs(frames[0].astype(float) - frames[-1].astype(float)).mean() > 1.0
    # every agent stays in view: agent pixels in every frame, none on the image border
    for f in frames:
        mask = _agent_mask(f)
        assert mask.sum() > 20
        assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def test_video_is_h264_at_the_scenario_fps(short_video):
    scenario, path, _ = short_video
    meta = iio.immeta(path, plugin="FFMPEG")
    assert meta["codec"] == "h264"
    assert meta["fps"] == pytest.approx(scenario.output.fps)
    assert tuple(meta["size"]) == (scenario.output.width, scenario.output.height)


def test_frame_count_for_fps_that_does_not_divide_the_timestep(tmp_path):
    output = {"fps": 7, "width": 96, "height": 64}
    scenario = formation_mj.scenario_from_dict(seed(duration=0.7, output=output))
    plant = formation_mj.build_plant(scenario)
    result = formation_mj.run(scenario, plant=plant)
    path = tmp_path / "odd.mp4"
    assert write_video(path, scenario, plant, result) == round(0.7 * 7) == 5
    frames = np.stack(list(iio.imiter(path)))
    assert frames.shape == (5, 64, 96, 3)


def test_frame_times_and_linear_interpolation():
    assert np.allclose(frame_times(2.0, 10), np.arange(20) / 10)
    assert len(frame_times(50.0, 30)) == 1500
    t = np.array([0.0, 0.01, 0.02])
    q = np.array([[[0.0, 1.0]], [[1.0, 3.0]], [[2.0, 5.0]]])  # (N, n=1, m=2)
    out = sample_positions(t, q, np.array([0.0, 0.005, 0.01, 0.02, 0.5]))
    assert out.shape == (5, 1, 2)
    assert np.allclose(out[:, 0, 0], [0.0, 0.5, 1.0, 2.0, 2.0])  # past the last row: held
    assert np.allclose(out[:, 0, 1], [1.0, 2.0, 3.0, 5.0, 5.0])


def test_video_size_rounds_odd_sides_up_to_even():
    assert video_size(640, 480) == (640, 480)
    assert video_size(641, 479) == (642, 480)


def _project(points, lookat, distance, fovy, aspect):
    """Pinhole projection of world points for MuJoCo's free camera; returns (x, y, depth)."""
    az, el = math.radians(AZIMUTH), math.radians(ELEVATION)
    fwd = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    eye = lookat - distance * fwd
    rel = points - eye
    depth = rel @ fwd
    tan_v = math.tan(math.radians(fovy) / 2)
    return (rel @ right) / (depth * aspect * tan_v), (rel @ up) / (depth * tan_v), depth


def test_camera_path_keeps_every_point_in_view_and_is_smooth():
    rng = np.random.default_rng(0)
    fps, F, G = 30, 300, 5
    t = np.arange(F) / fps
    # a group that drifts, spreads and contracts, with jittery members
    centre = np.stack([3 * t, np.sin(t), np.zeros(F)], axis=1)
    spread = 2 + 8 * np.abs(np.sin(0.5 * t))
    offsets = rng.normal(size=(G, 3)) * [1, 1, 0]
    pts = centre[:, None] + spread[:, None, None] * offsets[None] + rng.normal(scale=0.05, size=(F, G, 3))
    radii = np.full(G, 0.5)
    lookat, distance = camera_path(pts, radii, fps=fps, fovy=45.0, aspect=4 / 3)
    assert lookat.shape == (F, 3) and distance.shape == (F,)
    for j in range(F):
        x, y, depth = _project(pts[j], lookat[j], distance[j], 45.0, 4 / 3)
        assert (depth > 0).all()
        assert np.abs(x).max() < 1 and np.abs(y).max() < 1
    # smooth: frame-to-frame changes are small compared with the jitter-free motion
    assert np.abs(np.diff(lookat, axis=0)).max() < 0.3
    assert np.abs(np.diff(distance)).max() < 0.02 * distance.max()


def test_video_error_is_a_formation_error_with_exit_code_2():
    assert issubclass(VideoError, FormationError)
    assert VideoError.exit_code == 2


_NO_GL_SCRIPT = textwrap.dedent("""
    import os, sys
    import formation_mj
    import mujoco  # (formation_mj imports it on first use; here before MUJOCO_GL changes below)
    from formation_mj.sinks.video import VideoError, write_video
    if len(sys.argv) > 2:
        # after import: mujoco itself rejects an invalid MUJOCO_GL when it is imported
        os.environ["MUJOCO_GL"] = sys.argv[2]
    scenario = formation_mj.load_scenario(sys.argv[3], overrides=["duration=0.2", "output.fps=10"])
    plant = formation_mj.build_plant(scenario)
    result = formation_mj.run(scenario, plant=plant)
    try:
        write_video(sys.argv[1], scenario, plant, result)
    except VideoError as exc:
        print(f"error: {exc}")
        sys.exit(exc.exit_code)
    print("rendered")
""")


def _run_no_gl(tmp_path, env_changes, backend=""):
    env = dict(os.environ)
    env.pop("MUJOCO_GL", None)
    env.update(env_changes)
    out = tmp_path / "no_gl.mp4"
    proc = subprocess.run(
        [sys.executable, "-c", _NO_GL_SCRIPT, str(out), backend, str(SEED_FILE)],
        env=env, capture_output=True, text=True, timeout=120,
    )
    return proc, out


def test_invalid_mujoco_gl_raises_video_error(tmp_path):
    proc, out = _run_no_gl(tmp_path, {}, backend="nonexistent")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("error: cannot render video: no OpenGL context (MUJOCO_GL=nonexistent): ")
    assert "install libegl1 / run with MUJOCO_GL=osmesa" in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_missing_egl_driver_raises_video_error(tmp_path):
    # MUJOCO_GL=egl with no EGL vendor library: what a machine without an EGL driver looks like
    no_driver = {"MUJOCO_GL": "egl", "__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent.json"}
    proc, out = _run_no_gl(tmp_path, no_driver)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    line = proc.stdout.strip()
    assert line.startswith("error: cannot render video: no OpenGL context (MUJOCO_GL=egl): ")
    assert "\n" not in line
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_video_module_does_not_import_gl_at_import_time():
    # (formation_mj.run: the package's public names are imported on first use; the run path
    # loads what a video needs besides the video module)
    code = ("import sys, formation_mj, formation_mj.sinks; formation_mj.run; before = set(sys.modules); "
            "import formation_mj.sinks.video; print(sorted(set(sys.modules) - before))")
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "['formation_mj.sinks.video']"


def _stamp(frame: np.ndarray) -> np.ndarray:
    return frame[:22, :150].astype(int)


def _orange_mask(frame: np.ndarray) -> np.ndarray:
    """Pixels of the desired-position discs (orange: red high, blue low)."""
    f = frame.astype(int)
    return (f[..., 0] > 170) & (f[..., 0] - f[..., 2] > 90)


def test_frames_show_the_time_and_the_desired_positions(short_video):
    scenario, path, _ = short_video
    frames = np.stack(list(iio.imiter(path)))
    # the time stamp: a dark box with white text in the top-left corner, different at every frame
    for f in (frames[0], frames[7], frames[-1]):
        box = _stamp(f)
        assert (box.max(axis=-1) < 60).mean() > 0.5 and (box.min(axis=-1) > 180).sum() > 30
    assert np.abs(_stamp(frames[0]) - _stamp(frames[7])).max() > 100
    # the desired positions: one orange disc per agent, in every frame
    for f in frames:
        assert _orange_mask(f).sum() > 4 * 20


def test_trail_layout_fits_the_scene():
    assert trail_layout(30, 4) == (60, 3)  # 2 s at 30 fps, 24 points per agent at most
    frames, stride = trail_layout(30, 1000)
    assert frames == 60 and 60 / stride <= 3  # 3000 segments in all
    assert trail_layout(30, 5000) == (0, 1)  # not two points each: no trails


def test_group_camera_is_fixed_in_the_group_frame():
    rng = np.random.default_rng(2)
    fps, F, G = 30, 200, 4
    t = np.arange(F) / fps
    centre = np.stack([5 * t, 2 * t ** 2, np.zeros(F)], axis=1)
    offsets = rng.normal(size=(G, 3)) * [3, 3, 0]
    pts = centre[:, None] + offsets[None] * (1 + 0.5 * np.sin(t))[:, None, None]
    radii = np.full(G, 0.3)
    lookat, distance = group_camera_path(pts, radii, fps=fps, fovy=45.0, aspect=4 / 3, elevation=GROUP_ELEVATION)
    np.testing.assert_allclose(lookat, pts.mean(axis=1))  # exactly the centroid: the group stands still
    assert np.all(distance == distance[0])
    for j in range(F):
        x, y, depth = _project_at(pts[j], lookat[j], distance[j], GROUP_ELEVATION)
        assert (depth > 0).all() and np.abs(x).max() < 1 and np.abs(y).max() < 1


def _project_at(points, lookat, distance, elevation, fovy=45.0, aspect=4 / 3):
    az, el = math.radians(AZIMUTH), math.radians(elevation)
    fwd = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    rel = points - (lookat - distance * fwd)
    depth = rel @ fwd
    tan_v = math.tan(math.radians(fovy) / 2)
    return (rel @ right) / (depth * aspect * tan_v), (rel @ up) / (depth * tan_v), depth


def test_group_frame_video_from_the_command_line(tmp_path):
    from conftest import cli

    p = cli("run", SEED_FILE, "--out", tmp_path, "--set", "duration=1", "--set", "output.fps=10",
            "--set", "output.width=160", "--set", "output.height=120", "--video-frame", "group", "--no-rerun",
            "--no-plot", "--quiet")
    assert p.returncode == 0, p.stderr
    frames = np.stack(list(iio.imiter(tmp_path / "seed_ch6_ct.mp4")))
    assert frames.shape == (10, 120, 160, 3)
    # every agent in view in every frame (the camera is fixed in the group's frame, at the distance
    # the widest formation of the run needs: see test_group_camera_is_fixed_in_the_group_frame)
    for f in frames:
        mask = _agent_mask(f)
        assert mask.sum() > 4
        assert not (mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    doc = __import__("json").loads((tmp_path / "seed_ch6_ct.json").read_text())
    assert doc["scenario"]["output"]["video_frame"] == "group"


def test_the_desired_discs_look_as_the_readme_says(short_video):
    """The discs' RGBA is orange (1, 0.55, 0.1); lit by the scene they come out yellow, which is
    what the README tells a viewer to look for: the mean colour of the disc pixels of the
    frames has green near red and little blue (an orange would have green near half of red)."""
    from formation_mj.sinks import video

    assert video._DESIRED_RGBA[:3] == (1.0, 0.55, 0.1)
    _, path, _ = short_video
    frames = np.stack(list(iio.imiter(path))).astype(int)
    disc = _orange_mask(frames)  # (red high, blue low: orange and yellow alike)
    assert disc.sum() > len(frames) * 4 * 20
    r, g, b = frames[disc].mean(axis=0)
    assert r > 220 and g > 0.8 * r and b < 0.35 * r, (r, g, b)  # yellow, as rendered (not 255, 140, 25)
    text = " ".join((ROOT / "README.md").read_text().split())
    assert "the desired positions as yellow discs under the agents (RGBA 1, 0.55, 0.1: orange, rendered yellow" in text


def test_frames_draw_the_floor_and_a_robots_visual_geoms_not_its_collision_geoms(tmp_path):
    """Menagerie files keep collision meshes in geom group 3 beside the visual ones in group 2;
    the video turned group 3 on to show the floor, so three Pandas were drawn with their
    collision hulls over the visual meshes. The floor has a group of its own now."""
    import mujoco

    from formation_mj.model.builder import build
    from formation_mj.sinks.video import scene_option

    p = tmp_path / "robot.xml"
    p.write_text('<mujoco><worldbody><body name="link"><joint name="j" type="slide"/>'
                 '<geom name="visual" size=".1" group="2" contype="0" conaffinity="0"/>'
                 '<geom name="collision" type="box" size=".1 .1 .1" group="3"/></body></worldbody>'
                 '<actuator><motor joint="j"/></actuator></mujoco>')
    model, _, _ = build(p, 2)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    scene = mujoco.MjvScene(model, maxgeom=100)
    mujoco.mjv_updateScene(model, data, scene_option(mujoco), None, mujoco.MjvCamera(),
                           mujoco.mjtCatBit.mjCAT_ALL, scene)
    drawn = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, scene.geoms[k].objid) for k in range(scene.ngeom)
             if scene.geoms[k].objtype == mujoco.mjtObj.mjOBJ_GEOM}
    assert drawn == {"floor", "agent0/visual", "agent1/visual"}


def test_the_video_reports_its_frames_as_the_simulation_reports_its_steps(tmp_path):
    """`run --video` said nothing for the ~70 s it rendered after `simulating ... (100 %)`: now a stage
    line (frames, size, fps) and a line at each tenth of the frames on stderr, as the simulation's
    progress; none with --quiet."""
    from conftest import cli

    args = ("run", SEED_FILE, "--set", "duration=1", "--set", "output.fps=10", "--set", "output.width=160",
            "--set", "output.height=120", "--video", "--no-rerun", "--no-plot")
    p = cli(*args, "--out", tmp_path / "loud")
    assert p.returncode == 0, p.stderr
    assert "seed_ch6_ct: rendering video, 10 frames at 160x120, 10 fps" in p.stderr, p.stderr
    assert "seed_ch6_ct: rendering video, 1/10 frames (10 %)" in p.stderr, p.stderr
    assert "seed_ch6_ct: rendering video, 10/10 frames (100 %)" in p.stderr, p.stderr
    # the stage line comes after the simulation's last progress line and before the frames' lines
    assert p.stderr.rindex("simulating, 100/100 steps (100 %)") < p.stderr.index("rendering video, 10 frames")
    q = cli(*args, "--quiet", "--out", tmp_path / "quiet")
    assert q.returncode == 0, q.stderr
    assert "rendering video" not in q.stderr + q.stdout, q.stderr


def test_the_progress_callback_sees_every_frame_and_changes_no_byte(short_video, tmp_path):
    scenario, path, frames = short_video
    plant = formation_mj.build_plant(scenario)
    result = formation_mj.run(scenario, plant=plant)
    calls = []
    again = tmp_path / "again.mp4"
    assert write_video(again, scenario, plant, result, progress=lambda k, n: calls.append((k, n))) == frames
    assert calls == [(k, frames) for k in range(1, frames + 1)]
    assert again.read_bytes() == path.read_bytes()
