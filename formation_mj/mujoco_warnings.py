"""MuJoCo's warnings, kept by formation_mj.

With no handler installed, MuJoCo prints a warning and appends it to ``MUJOCO_LOG.TXT`` in the
working directory: a file outside the run's output folder, in the user's current directory.
Every MuJoCo call of formation_mj that can warn runs inside :func:`captured`, and the caller
decides what the messages mean (a run reports the ones that did not stop it, see
:func:`distinct`).
"""

from __future__ import annotations

import contextlib
import re

import mujoco

_NUMBER = re.compile(r"[-+]?\d[\d.]*(?:e[-+]?\d+)?")
_TIME = re.compile(r"\s*Time\s*=\s*[-+0-9.e]+\.?\s*$")


@contextlib.contextmanager
def captured(sink: list | None = None):
    """MuJoCo's warnings during the block, appended to ``sink`` (a new list when None), which
    is yielded; the previous handler is restored afterwards."""
    sink = [] if sink is None else sink
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(sink.append)
    try:
        yield sink
    finally:
        mujoco.set_mju_user_warning(previous)


def distinct(messages) -> tuple[str, ...]:
    """One line per kind of warning, its first occurrence (the same text with other numbers is
    the same kind: "Too many contacts ... (ncon = 5050)"), with ", N times" when it came more
    than once, and MuJoCo's "Time = t" kept as "at t = t s"."""
    first: dict[str, str] = {}
    count: dict[str, int] = {}
    for msg in messages:
        text = " ".join(str(msg).split())
        text = text[len("WARNING:"):].strip() if text.upper().startswith("WARNING:") else text
        if not text:
            continue
        body = _TIME.sub("", text).rstrip(". ")
        key = _NUMBER.sub("#", body)
        if key not in first:
            time = _TIME.search(text)
            at = f" (at t = {float(_NUMBER.search(time.group(0)).group(0).rstrip('.')):g} s)" if time else ""
            first[key] = body + at
        count[key] = count.get(key, 0) + 1
    return tuple(line + (f", {count[k]} times" if count[k] > 1 else "") for k, line in first.items())
