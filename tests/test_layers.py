"""The package's layering, read from its source with ``ast`` (nothing is imported):

* no import cycle among its modules, counting imports inside functions too (a lazy import
  is still a dependency: it only hides the circle until the function runs);
* no module but ``__main__`` imports the CLI module: commands share helpers that live below
  both (:mod:`formation_mj.outputs`);
* controllers never import MuJoCo or rerun, and never name a MuJoCo stepping function.
"""

from __future__ import annotations

import ast

import pytest
from conftest import ROOT

PKG = "formation_mj"
COMMANDS = {"compare", "sweep", "tune", "identify", "bench", "reproduce", "physical"}
STEPPING = {"mj_step", "mj_step1", "mj_step2", "mj_forward", "mj_rnePostConstraint", "rollout"}


def _modules() -> dict[str, tuple]:
    """{dotted module name: (path, is_package)} for every .py file of the package."""
    out = {}
    for path in sorted((ROOT / PKG).rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        out[".".join(parts)] = (path, is_pkg)
    return out


def _imports(name: str, path, is_pkg: bool, modules) -> list[tuple[str, int]]:
    """(imported module, line) for every import of a package module by ``name``: ``from . import
    x`` counts as importing the submodule x when there is one, else the package itself."""
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(here[:len(here) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for a in node.names:
                sub = f"{base}.{a.name}"
                found.append((sub if sub in modules else base, node.lineno))
    return found


def _graph():
    modules = _modules()
    edges = {}
    for name, (path, is_pkg) in modules.items():
        edges[name] = {(t, line) for t, line in _imports(name, path, is_pkg, modules)}
    return modules, edges


def _cycles(nodes, succ) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, stack, on, comps, counter = {}, {}, [], set(), [], [0]
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(sorted(succ[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(succ[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        comps.append(sorted(comp))
    return comps


def test_the_cycle_finder_finds_a_cycle():
    """The check below could fail: a -> b -> c -> a is reported, d is not."""
    succ = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(list(succ), succ) == [["a", "b", "c"]]


def test_the_package_has_no_import_cycle():
    modules, edges = _graph()
    assert len(modules) > 30
    succ = {m: {t for t, _ in edges[m] if t in modules} for m in modules}
    cli = next(m for m in modules if m.endswith(".cli"))
    assert any(t.endswith(".compare") for t in succ[cli])  # an import inside a function counts
    cycles = _cycles(list(modules), succ)
    detail = ["  " + " | ".join(f"{a} -> {', '.join(sorted(t for t in succ[a] if t in c))}" for a in c)
              for c in cycles]
    assert not cycles, "import cycles:\n" + "\n".join(detail)


def test_no_module_imports_the_cli():
    modules, edges = _graph()
    cli = [m for m in modules if m.rsplit(".", 1)[-1] == "cli"]
    assert len(cli) == 1
    commands = {m for m in modules if m.rsplit(".", 1)[-1] in COMMANDS}
    assert len(commands) == len(COMMANDS), sorted(commands)
    bad = [f"{m}:{line}" for m in modules for t, line in edges[m]
           if t == cli[0] and m.rsplit(".", 1)[-1] != "__main__"]
    assert not bad, f"import {cli[0]} (its helpers belong in formation_mj.outputs): {bad}"


@pytest.mark.parametrize("name", [m for m in _modules() if ".controllers" in m])
def test_a_controller_never_steps_mujoco_nor_imports_rerun(name):
    path, _ = _modules()[name]
    tree = ast.parse(path.read_text())
    imported = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    imported += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and not n.level]
    assert not [m for m in imported if m.split(".")[0] in ("mujoco", "rerun")], imported
    named = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    named |= {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    assert not named & STEPPING, sorted(named & STEPPING)


#: The simulation core: no function longer than a screen (about 80 lines, docstring included).
#: formation_mj.simulation._kernels is left out: its numba kernels are written flat on purpose (one
#: compiled function per law stage, no calls that numba would have to inline).
CORE = ("formation_mj.simulation.sim", "formation_mj.simulation.plant", "formation_mj.simulation.sources", "formation_mj.simulation.law_stage",
        "formation_mj.simulation.recorder", "formation_mj.simulation.step_loop", "formation_mj.simulation._native", "formation_mj.maths.sensing",
        "formation_mj.simulation.runner", "formation_mj.simulation.sensed_path", "formation_mj.simulation.sensed_stage",
        "formation_mj.simulation._sensing_kernels")
MAX_LINES = 80


def _long_functions(path, limit):
    tree = ast.parse(path.read_text())
    return [(n.name, n.end_lineno - n.lineno + 1) for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > limit]


def test_the_length_check_sees_a_long_function(tmp_path):
    src = tmp_path / "long.py"
    src.write_text("def f():\n" + "    x = 1\n" * MAX_LINES + "\n\ndef g():\n    return 1\n")
    assert _long_functions(src, MAX_LINES) == [("f", MAX_LINES + 1)]


@pytest.mark.parametrize("name", CORE)
def test_no_function_in_the_simulation_core_is_longer_than_a_screen(name):
    modules = _modules()
    assert name in modules, f"{name}: not a module of the package (moved? update CORE)"
    assert not _long_functions(modules[name][0], MAX_LINES)


# -- layers ----------------------------------------------------------------------------------
#: The package's layers, lowest first: a module imports from its own layer or lower ones only.
#: "base" is the top-level modules (errors, inputs, outputs, values, _gl); "api" the package's
#: __init__ (formation_mj.run, ...), which only commands and __main__ may use.
LAYERS = ("base", "maths", "controllers", "model", "simulation", "sinks", "api", "commands", "main")


def _layer(module: str) -> str:
    parts = module.split(".")
    if module == PKG:
        return "api"
    if parts[1] == "__main__":
        return "main"
    return parts[1] if len(parts) > 2 or parts[1] in LAYERS else "base"


def test_every_module_sits_in_a_layer_package():
    modules = _modules()
    assert {_layer(m) for m in modules} == set(LAYERS), sorted({_layer(m) for m in modules})
    for layer in LAYERS:
        if layer not in ("base", "api", "main"):
            assert (ROOT / PKG / layer / "__init__.py").is_file(), layer


def test_no_module_imports_a_higher_layer():
    modules, edges = _graph()
    rank = {name: i for i, name in enumerate(LAYERS)}
    bad = [f"{m}:{line} -> {t}" for m in modules for t, line in edges[m]
           if t in modules and rank[_layer(t)] > rank[_layer(m)]]
    assert not bad, "imports of a higher layer:\n  " + "\n  ".join(sorted(bad))


def test_listing_and_validating_load_no_simulation_core():
    """`formation-mj list`, `validate` and `--help` answer without loading the simulation core
    and numba (about 2 s of imports): the package's public names and the commands' imports of
    the runner are lazy. In a fresh interpreter, so that nothing else imported them first."""
    import subprocess
    import sys

    code = ("import sys, io, contextlib\n"
            "from formation_mj.commands.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    assert main(['list']) == 0\n"
            "    assert main(['validate', 'scenarios/seed_ch6_ct.toml']) == 0\n"
            "heavy = sorted(k for k in sys.modules if k == 'numba' or k.startswith('formation_mj.simulation.')\n"
            "               and k != 'formation_mj.simulation.memory')\n"
            "assert not heavy, heavy\n"
            "import formation_mj\n"
            "assert callable(formation_mj.run) and 'formation_mj.simulation.runner' in sys.modules\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
