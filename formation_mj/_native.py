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
from numba import carray, cfunc, types
from numba.extending import intrinsic

from . import _kernels

WORD_TIME = 20081       # mjData.time, in 8-byte words from the struct's start (mujoco 4.0.x)
WORD_USERDATA = 20101   # mjData.userdata (a pointer)

SLOTS = ("n", "m", "law", "switching", "hold", "step", "boundary", "row", "base", "chunk", "miss",
         "K", "N", "qpos", "qvel", "act", "ctrl", "bias", "passive", "M", "nomdot", "T0", "TH", "R0", "RH",
         "P", "IX", "JX", "PH", "OUT", "REC", "RS", "F")
S = {name: i for i, name in enumerate(SLOTS)}


@intrinsic
def _ptr(typingctx, addr):
    """An int64 address as a ``void *``."""
    sig = types.voidptr(types.int64)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.voidptr))

    return sig, codegen


@cfunc(types.void(types.voidptr, types.voidptr), cache=True)
def control(m_ptr, d_ptr):
    words = carray(d_ptr, (WORD_USERDATA + 1,), np.int64)
    t = carray(d_ptr, (WORD_TIME + 1,), np.float64)[WORD_TIME]
    C = carray(_ptr(carray(_ptr(words[WORD_USERDATA]), (1,), np.int64)[0]), (len(SLOTS),), np.int64)
    n, m = C[0], C[1]
    nv = n * m
    chunk = C[9]
    k = C[5] - C[8]
    T0 = carray(_ptr(C[21]), (chunk + 1,), np.float64)
    TH = carray(_ptr(C[22]), (chunk,), np.float64)
    if t == T0[k]:
        ref = carray(_ptr(C[23]), (chunk + 1, 3, n, m), np.float64)[k]
    elif k < chunk and t == TH[k]:
        ref = carray(_ptr(C[24]), (chunk, 3, n, m), np.float64)[k]
    elif t == T0[k + 1]:
        ref = carray(_ptr(C[23]), (chunk + 1, 3, n, m), np.float64)[k + 1]
    else:
        C[10] = 1
        return
    boundary = C[6] == 1
    row = -1
    if boundary:
        C[6] = 0
        row = C[7]
    hold = C[4]
    step = C[5]
    apply = hold == 0 or (boundary and step % hold == 0)  # hold 0: continuous control
    need_ta = apply and hold > 0
    F = carray(_ptr(C[32]), (1,), np.float64)
    has_mdot = C[2] < 0  # never: a runtime value, so the kernel is the same specialisation as in Python
    _kernels.stage(C[2], C[3], has_mdot, apply, need_ta, row, t, F[0],
                   carray(_ptr(C[13]), (n, m), np.float64), carray(_ptr(C[14]), (n, m), np.float64),
                   carray(_ptr(C[15]), (m,), np.float64), carray(_ptr(C[16]), (nv + m,), np.float64),
                   carray(_ptr(C[17]), (n, m), np.float64), carray(_ptr(C[18]), (n, m), np.float64),
                   carray(_ptr(C[19]), (n, m, m), np.float64), carray(_ptr(C[20]), (1, 1, 1), np.float64),
                   ref, carray(_ptr(C[25]), (5, n, m), np.float64), carray(_ptr(C[26]), (2, n, m), np.int64),
                   carray(_ptr(C[27]), (2, m), np.int64), carray(_ptr(C[28]), (2, n, m, m), np.float64),
                   carray(_ptr(C[29]), (12, n, m), np.float64), carray(_ptr(C[30]), (C[11], C[12], n, m), np.float64),
                   carray(_ptr(C[31]), (2, C[12]), np.float64))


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
