"""Repository hygiene that CI would not notice by itself."""

from __future__ import annotations

import re
import subprocess

from conftest import ROOT


def _readme_commands():
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)\n```", text, flags=re.S)
    return blocks[0].strip(), blocks[1].strip()


def test_readme_opens_with_run_and_test_commands():
    run, test = _readme_commands()
    assert "formation-mj run scenarios/seed_ch6_ct.toml" in run and "pip install" in run
    assert "pytest" in test and ".[test]" in test


def test_readme_says_how_long_the_tests_take():
    text = (ROOT / "README.md").read_text()
    after = text[text.index(_readme_commands()[1]):][:800]  # right after the test command
    assert re.search(r"whole suite takes about \d+ minutes on 2 idle cores", after), after


def test_ci_runs_exactly_the_readme_test_command():
    _, test = _readme_commands()
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert test in ci


def test_ci_also_tests_the_compiled_path_on_the_oldest_supported_mujoco():
    """pyproject's lower bound on mujoco is the version .ci/run pins in its second venv, and that
    venv runs the compiled-path tests (the ones a struct layout change would break)."""
    from packaging.requirements import Requirement
    from packaging.version import Version

    import tomllib

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    spec = next(Requirement(d) for d in deps if Requirement(d).name == "mujoco").specifier
    lower = [s.version for s in spec if s.operator == ">="]
    assert len(lower) == 1, spec
    pins = [line for line in (ROOT / ".ci" / "constraints-oldest.txt").read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    assert len(pins) == 1 and Requirement(pins[0]).name == "mujoco", pins
    pinned = next(iter(Requirement(pins[0]).specifier))
    assert pinned.operator == "==" and Version(pinned.version) == Version(lower[0]), (pinned, lower)
    ci = (ROOT / ".ci" / "run").read_text()
    assert "-c .ci/constraints-oldest.txt" in ci
    for name in ("test_kernels", "test_control_path", "test_native_inertia", "test_sensed_path", "test_sensed_kernels"):
        assert f"tests/{name}.py" in ci.splitlines()[-1], name  # (the sensed kernels call MuJoCo from numba too)


def test_generated_outputs_are_ignored_and_not_tracked():
    ignore = (ROOT / ".gitignore").read_text().split()
    for pattern in ("runs/", "*.rrd", "*.mp4", "*.npz", "MUJOCO_LOG.TXT"):
        assert pattern in ignore
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    assert not [f for f in tracked if re.search(r"\.(rrd|mp4|npz)$|(^|/)runs/|(^|/)MUJOCO_LOG\.TXT$", f)]


def test_no_merge_conflict_markers_are_committed():
    """A merge that was resolved by hand leaves no conflict markers in any tracked text file."""
    import subprocess

    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    bad = []
    for name in files:
        path = ROOT / name
        if path.suffix not in (".py", ".md", ".toml", ".txt", ".xml", ".cfg", "") or not path.is_file():
            continue
        for k, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if line.startswith(("<<<<<<< ", ">>>>>>> ")) or line == "=======":
                bad.append(f"{name}:{k}")
    assert not bad, bad


def test_no_module_defines_a_top_level_name_twice():
    """A second ``def f`` at module level silently replaces the first (a merge can leave one
    behind: recording.py once held three ``_eye``s); only the last is ever called."""
    import ast

    twice = []
    for path in sorted((ROOT / "formation_mj").rglob("*.py")):
        seen = set()
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                if node.name in seen:
                    twice.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}")
                seen.add(node.name)
    assert not twice, twice
