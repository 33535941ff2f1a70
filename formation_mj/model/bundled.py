"""The bundled scenarios: the files ``formation-mj list`` prints, found by name from any folder.

Imports nothing heavy (no MuJoCo): the command line uses :func:`scenario_path` as the ``type``
of every SCENARIO argument while it builds its parser.
"""

from __future__ import annotations

import difflib
from pathlib import Path

#: The bundled scenarios; in a source checkout, next to the package.
SCENARIOS_DIR = Path(__file__).resolve().parents[2] / "scenarios"


def bundled_names() -> list[str]:
    """The names ``formation-mj list`` prints (the bundled files' stems), sorted."""
    return sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml"))


def scenario_path(text, *, folder=None) -> Path:
    """A SCENARIO argument as a file: the path itself when it exists and is no directory (or has
    a folder in it); else, for a bare name, ``NAME.toml`` in the current folder, then the bundled
    scenario of that name (``seed_ch6_ct`` or ``seed_ch6_ct.toml``); else the path unchanged, for
    the loader to report as missing or as a directory.

    ``folder``: the folder a relative path is relative to and a bare name is looked for in first
    (a sweep spec's ``base``: the spec's folder); None, the current folder.

    A directory of the bare name (``--out seed_ch6_ct`` makes one) is not "a file of that name
    in the current folder": the bundled scenario is still found through it."""
    path = Path(text)
    here = Path(folder or "") / path  # (an absolute path stays itself)
    explicit = len(path.parts) != 1 or "/" in str(text)  # ("./seed_ch6_ct" has one part)
    if explicit or (here.exists() and not here.is_dir()):
        return here
    local = Path(folder or "") / f"{path.name}.toml"
    if path.suffix != ".toml" and local.is_file():
        return local
    bundled = SCENARIOS_DIR / (path.name if path.suffix == ".toml" else f"{path.name}.toml")
    return bundled if bundled.is_file() else here


def bundled_hint(path: Path) -> str:
    """For a missing bare name: what the bundled list offers (appended to "file not found")."""
    path = Path(path)
    if len(path.parts) != 1:
        return ""
    if path.name in [x for n in bundled_names() for x in (n, f"{n}.toml")]:  # (./NAME, Path("NAME"): a file)
        name = path.name.removesuffix(".toml")
        return (f" (taken as a path: './{path.name}' and a pathlib.Path name a file; the bundled scenario {name} "
                f"is named by the bare name as a str: formation-mj run {name}, "
                f"formation_mj.load_scenario({name!r}))")
    names = [n for n in bundled_names() if path.name not in (n, f"{n}.toml")]  # (never the name given)
    close = difflib.get_close_matches(path.stem, names, n=1, cutoff=0.6)
    if close:
        return f" (nor a bundled scenario; did you mean '{close[0]}'? see formation-mj list)"
    return " (nor a bundled scenario: see formation-mj list)"
