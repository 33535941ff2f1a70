"""A native MuJoCo control callback: the per-stage law with no Python in the loop.

``mujoco.set_mjcb_control`` accepts a C function pointer as well as a Python callable. This
module compiles one with numba (``cfunc``, cached on disk) that reads the stage's time and a
context pointer from ``mjData`` and runs :func:`formation_mj._kernels.stage`, the same kernel
the Python callback calls. The Python loop in :mod:`formation_mj.sim` still calls
``mj_step`` once per step and keeps the per-step bookkeeping (step index, record row,
reference chunks) in the context array, so a stage costs the kernel alone.

It is used only where it is exactly equivalent to the Python path: the plant's own terms
(exact model, constant inertia, read from the stage's ``qfrc_bias`` and ``qfrc_passive``) and
the laws the kernels implement. The two word offsets below are the positions of
``mjData.time`` and ``mjData.userdata`` in the mjData struct of mujoco 4.0.x; :func:`available`
checks them against the live struct and the runner falls back to the Python callback when
they do not match (another MuJoCo version), so a wrong offset is never used.

Context layout (int64 array, see :data:`SLOTS`): sizes and flags, then the addresses of the
arrays the kernel reads and writes. A stage whose time is not in the reference table sets the
``miss`` slot and leaves the ctrl alone; the runner then repeats the run on the Python path.
"""

from __future__ import annotations

import ctypes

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
    """Loads the compiled callback (numba's cache) so the first run is not charged with it."""
    _kernels.warm_up()
    control.address  # noqa: B018 - forces compilation / cache load
