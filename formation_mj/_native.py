"""A native MuJoCo control callback: the per-stage law with no Python in the loop.

``mujoco.set_mjcb_control`` accepts a C function pointer as well as a Python callable. This
module compiles one with numba (``cfunc``, cached on disk) that reads the stage's time and a
context pointer from ``mjData`` and runs :func:`formation_mj._kernels.stage`, the same kernel
the Python callback calls. The Python loop in :mod:`formation_mj.sim` still calls
``mj_step`` once per step and keeps the per-step bookkeeping (step index, record row,
reference chunks) in the context array, so a stage costs the kernel alone.

It is used only where it is exactly equivalent to the Python path, for the laws the kernels
implement and constant inertia: with the exact model it reads the plant's own terms (the
stage's ``qfrc_bias`` and ``qfrc_passive``); with an estimate model it copies the stage's
state into the estimate's data and calls that model's ``mj_fwdPosition`` and
``mj_fwdVelocity`` (addresses from :func:`function_address`), the very calls
``ModelTerms.evaluate`` makes, and reads the estimate's ``qfrc_bias`` and ``qfrc_passive``.
That needs an estimate whose forward pass needs memory bounded by its structure (see
``sim._bounded_memory``): a MuJoCo error raised inside a direct C call would end the process.
Disturbances F(t) are read from tables sampled with the reference's (``D0``, ``DH``), written
to ``qfrc_applied``, and the controller's belief F^ is folded into the law's terms in the
order the Python callback uses. The two word offsets below are the positions of
``mjData.time`` and ``mjData.userdata`` in the mjData struct of mujoco 4.0.x; :func:`available`
checks them against the live struct and the runner falls back to the Python callback when
they do not match (another MuJoCo version), so a wrong offset is never used.

Context layout (int64 array, see :data:`SLOTS`): sizes and flags, then the addresses of the
arrays the kernel reads and writes. A stage whose time is not in the reference table sets the
``miss`` slot and leaves the ctrl alone; the runner then repeats the run on the Python path.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import mujoco
import numpy as np

from . import _kernels
from ._kernels import SLOTS, WORD_TIME, WORD_USERDATA, control  # noqa: F401  (one source file, see there)

S = {name: i for i, name in enumerate(SLOTS)}


def available(model, data) -> bool:
    """True when this MuJoCo's mjData has ``time`` and ``userdata`` where :func:`control`
    reads them, and the model has room for the context pointer."""
    if model.nuserdata < 1:
        return False
    words = np.ctypeslib.as_array((ctypes.c_int64 * (WORD_USERDATA + 1)).from_address(data._address))
    if words[WORD_USERDATA] != data.userdata.ctypes.data:
        return False
    saved = data.time
    try:
        data.time = 1.2345678901234567e-7
        return bool(words.view(np.float64)[WORD_TIME] == data.time)
    finally:
        data.time = saved


def context(arrays: dict, scalars: dict) -> np.ndarray:
    """The int64 context: ``scalars`` by slot name, ``arrays`` by slot name (C-contiguous,
    dtype-checked by the caller) stored as addresses. The caller keeps the arrays alive."""
    C = np.zeros(len(SLOTS), dtype=np.int64)
    for name, value in scalars.items():
        C[S[name]] = value
    for name, arr in arrays.items():
        if not arr.flags.c_contiguous:
            raise ValueError(f"{name} must be C-contiguous")
        C[S[name]] = arr.ctypes.data
    return C


def install_context(data, C: np.ndarray) -> None:
    """Points ``mjData.userdata[0]`` at the context array."""
    data.userdata.view(np.int64)[0] = C.ctypes.data


def warm_up() -> None:
    """Loads the compiled callback and step loop (numba's cache) so the first run is not
    charged with them."""
    _kernels.warm_up()
    control.address  # noqa: B018 - forces compilation / cache load
    z = np.zeros(1)
    _kernels.step_loop(0, 0, 0, np.zeros(len(SLOTS), dtype=np.int64), 0, 0, 1, z, z, z, 1e8,
                       np.zeros(1, dtype=np.int32), np.zeros(1, dtype=np.int64), 0, -1)


# ---- the compiled step loop ------------------------------------------------------------------
# ``_kernels.step_loop`` calls MuJoCo's C ``mj_step`` directly (no Python between steps). It
# needs the address of ``mj_step`` in the very library the bindings use (the control callback
# is a global of that library) and the int32 word offsets of the warning counters and ``ncon``
# in mjData, both found and checked at run time below; anything unexpected disables the loop.
_WARNINGS = int(mujoco.mjtWarning.mjNWARNING)


_PROBE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)(lambda m, d: None)


@functools.lru_cache(maxsize=1)
def _library():
    """MuJoCo's shared library as loaded by the bindings, or None. ``dlopen`` of the same file
    returns the loaded copy; that it is that copy is checked: it must hold the callback global
    that ``mujoco.set_mjcb_control`` sets."""
    files = sorted(Path(mujoco.__file__).parent.glob("libmujoco.so*"))
    if not files:
        return None
    try:
        lib = ctypes.CDLL(str(files[0]))
        slot = ctypes.c_void_p.in_dll(lib, "mjcb_control")
    except (OSError, ValueError):
        return None
    previous = mujoco.get_mjcb_control()
    try:
        mujoco.set_mjcb_control(_PROBE)
        same = slot.value == ctypes.cast(_PROBE, ctypes.c_void_p).value
    finally:
        mujoco.set_mjcb_control(previous)
    return lib if same else None


def _find(words: np.ndarray, setter, values) -> list[int] | None:
    """The positions of ``values`` (written by ``setter``) in ``words``, each found once."""
    setter(values)
    found = []
    for v in values:
        hits = np.flatnonzero(words == v)
        if len(hits) != 1:
            return None
        found.append(int(hits[0]))
    return found


def function_address(name: str) -> int | None:
    """The address of the MuJoCo C function ``name`` in the library the bindings use, or None."""
    lib = _library()
    if lib is None or not hasattr(lib, name):
        return None
    return ctypes.cast(getattr(lib, name), ctypes.c_void_p).value


_OFFSETS: dict = {}


def loop_layout(data) -> dict | None:
    """What :func:`formation_mj._kernels.step_loop` needs about ``data``, or None when the
    compiled loop cannot be used with this MuJoCo: ``fn`` (the address of ``mj_step``),
    ``ints`` (mjData as int32 words, up to ``time``), ``warning`` (the word of each warning
    counter, by mjtWarning) and ``ncon`` (the word of the contact count)."""
    fn = function_address("mj_step")
    if fn is None:
        return None
    ints = np.ctypeslib.as_array((ctypes.c_int32 * (2 * WORD_TIME)).from_address(data._address))
    if _OFFSETS:  # struct offsets: the same for every mjData of this library, probed once
        return {"fn": fn, "ints": ints, **_OFFSETS}
    saved_w = [data.warning[w].number for w in range(_WARNINGS)]
    saved_ncon = data.ncon

    def set_warnings(values):
        for w, v in enumerate(values):
            data.warning[w].number = int(v)

    def set_ncon(values):
        data.ncon = int(values[0])

    try:
        warning = _find(ints, set_warnings, [0x5EED0000 + 7919 * w for w in range(_WARNINGS)])
        ncon = _find(ints, set_ncon, [0x5EED7777])
    finally:
        set_warnings(saved_w)
        data.ncon = saved_ncon
    if warning is None or ncon is None or np.any(np.diff(warning) != 2):  # mjWarningStat: 2 ints
        return None
    _OFFSETS.update(warning=warning, ncon=ncon[0])
    return {"fn": fn, "ints": ints, "warning": warning, "ncon": ncon[0]}
