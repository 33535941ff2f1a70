"""A native MuJoCo control callback: the per-stage law with no Python in the loop.

``mujoco.set_mjcb_control`` accepts a C function pointer as well as a Python callable. This
module compiles one with numba (``cfunc``, cached on disk) that reads the stage's time from
``mjData`` and runs :func:`formation_mj.simulation._kernels.stage`, the same kernel the Python callback
calls. The Python loop in :mod:`formation_mj.simulation.sim` still calls ``mj_step`` once per step and
keeps the per-step bookkeeping (step index, record row, reference chunks) in the context
array, so a stage costs the kernel alone. It is one cfunc per law family (:func:`callback`),
compiled when a run first needs it, so that a run compiles the paths its context takes only.

It is used only where it is exactly equivalent to the Python path, for the laws the kernels
implement: with the exact model it reads the plant's own terms (the stage's ``qfrc_bias`` and
``qfrc_passive``, and for configuration-dependent agents M(q) from the stage's sparse ``M``);
with an estimate model, or where the law needs Mdot of configuration-dependent agents, it
copies the stage's state into the evaluated model's data and calls that model's
``mj_fwdPosition`` and ``mj_fwdVelocity`` (addresses from :func:`function_address`), the very
calls ``ModelTerms.evaluate`` makes, reads its ``qfrc_bias``, ``qfrc_passive`` and ``M``, and
forms Mdot by RNE polarisation with ``mj_comVel`` + ``mj_rne`` (:func:`rne_functions`), as
:mod:`formation_mj.model.terms` does.
That needs an estimate whose forward pass needs memory bounded by its structure (see
``sim._bounded_memory``): a MuJoCo error raised inside a direct C call would end the process.
Disturbances F(t) are read from tables sampled with the reference's (``D0``, ``DH``), written
to ``qfrc_applied``, and the controller's belief F^ is folded into the law's terms in the
order the Python callback uses.

**No struct layout is compiled in.** The callback finds its context through a process-global
slot (:data:`formation_mj.simulation._kernels.CONTEXT_SYMBOL`, see there), not through a field of mjData,
and reads ``mjData.time`` at a word offset that :func:`time_word` locates at run time on this
very MuJoCo: it writes two sentinel times and requires each to appear exactly once, at the same
word, within the part of the struct the bindings show to be inside it (the fixed-size arrays
``energy`` and ``solver_*`` that the bindings expose as views into the struct; their offsets must
agree between two mjData of different models, which arena arrays never do). :func:`available`
re-checks that offset on each run's own data. Where any of this fails, :func:`available` gives
the reason, the runner takes the Python callback (same numbers, slower), the run's
``control_path`` says ``"python"`` with that reason, and the runner warns once per process.

Context layout (int64 array, see :data:`SLOTS`): sizes and flags, then the addresses of the
arrays the kernel reads and writes, the address of the mjData it belongs to and the word of
``time``. A stage whose time is not in the reference table sets the ``miss`` slot and leaves
the ctrl alone; the runner then repeats the run on the Python path (or, when MuJoCo has reset
the data after a bad state, reports the divergence).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import re
from pathlib import Path

import mujoco
import numpy as np

from . import _kernels, _reference_kernels
from ..compile_notice import compiling
from ..model.agents import no_control_callback
from ._kernels import SLOTS

S = {name: i for i, name in enumerate(SLOTS)}

# Two sentinel times: exact binary fractions far from any time, count or pointer mjData holds.
_SENTINELS = (-1.2345678901234567e-7 * 2.0 ** -40, 7.654321098765432e-9 * 2.0 ** -41)
# The fixed-size arrays of mjData itself (not of its arena) that the bindings expose as views.
_STRUCT_ARRAYS = ("energy", "solver_niter", "solver_nnz", "solver_fwdinv")
_PROBE_XML = ("<mujoco><worldbody><body><joint type='slide'/><geom size='.1' mass='1'/></body>"
              "<body pos='1 0 0'><joint type='hinge'/><geom size='.1' mass='1'/></body></worldbody></mujoco>")


def _struct_bytes(data) -> dict[str, int]:
    """Offset (bytes from the struct's start) of the end of each struct-array view of ``data``."""
    out = {}
    for name in _STRUCT_ARRAYS:
        arr = getattr(data, name, None)
        if isinstance(arr, np.ndarray):
            out[name] = arr.ctypes.data - data._address + arr.nbytes
    return out


def _words(data, count: int) -> np.ndarray:
    """The first ``count`` 8-byte words of ``data``'s mjData struct, as a float64 view."""
    return np.ctypeslib.as_array((ctypes.c_double * count).from_address(data._address))


def _find_time(data, bound: int) -> int | None:
    """The one word among the first ``bound`` at which both sentinel times appear, or None."""
    words = _words(data, bound)
    saved = data.time
    try:
        found = set()
        for value in _SENTINELS:
            data.time = value
            hits = np.flatnonzero(words == value)
            if len(hits) != 1:
                return None
            found.add(int(hits[0]))
        return found.pop() if len(found) == 1 else None
    finally:
        data.time = saved


@functools.lru_cache(maxsize=1)
def time_word() -> tuple[int | None, str | None]:
    """(word offset of ``mjData.time`` in this MuJoCo, None) or (None, the reason it was not
    found). Probed once per process on two mjData of different models."""
    if _kernels.CONTEXT_ERROR is not None:
        return None, _kernels.CONTEXT_ERROR
    with no_control_callback():  # (the compiler runs a forward pass: not through a caller's callback)
        datas = [mujoco.MjData(mujoco.MjModel.from_xml_string(_PROBE_XML)),
                 mujoco.MjData(mujoco.MjModel.from_xml_string("<mujoco/>"))]
    ends = [_struct_bytes(d) for d in datas]
    if not ends[0] or ends[0] != ends[1]:
        return None, (f"mujoco {mujoco.__version__}: the bindings expose no fixed-size mjData array "
                      f"({', '.join(_STRUCT_ARRAYS)}) at one offset, so the struct cannot be bounded")
    bound = max(ends[0].values()) // 8
    words = [_find_time(d, bound) for d in datas]
    if words[0] is None or words[0] != words[1]:
        return None, (f"mujoco {mujoco.__version__}: mjData.time not found exactly once in the first "
                      f"{bound} words of the struct")
    return words[0], None


def available(model, data) -> tuple[bool, str | None]:
    """(True, None) when the compiled callback can run on ``data``: ``mjData.time`` located
    (:func:`time_word`) and confirmed on this very data; else (False, the reason, one line)."""
    word, reason = time_word()
    if word is None:
        return False, reason
    words = _words(data, word + 1)
    saved = data.time
    try:
        for value in _SENTINELS:
            data.time = value
            if words[word] != value:
                return False, f"mujoco {mujoco.__version__}: mjData.time is not at word {word} of this run's data"
        return True, None
    finally:
        data.time = saved


def context(arrays: dict, scalars: dict, data) -> np.ndarray:
    """The int64 context for a run on ``data``: ``scalars`` by slot name, ``arrays`` by slot
    name (C-contiguous, dtype-checked by the caller) stored as addresses, the address of
    ``data`` and the word of its ``time``. The caller keeps the arrays alive."""
    C = np.zeros(len(SLOTS), dtype=np.int64)
    for name, value in scalars.items():
        C[S[name]] = value
    for name, arr in arrays.items():
        if not arr.flags.c_contiguous:
            raise ValueError(f"{name} must be C-contiguous")
        C[S[name]] = arr.ctypes.data
    C[S["data"]] = data._address
    C[S["wtime"]] = time_word()[0]
    return C


def install_context(C: np.ndarray | None) -> None:
    """Points the compiled callback at the context ``C`` (None: at no context, so that it
    does nothing). The caller keeps ``C`` alive while it is installed."""
    _kernels.CONTEXT_SLOT.value = 0 if C is None else C.ctypes.data


def callback(C: np.ndarray, *, sensed: bool = False):
    """(the compiled callback for the context ``C``, None), or (None, the reason it is not
    available): the cfunc of C's law family (:func:`formation_mj.simulation._kernels.family_of`;
    ``sensed``: the integrator stages of a sensed run, :mod:`formation_mj.simulation.sensed_path`),
    compiled, or loaded from numba's cache, at its first use in a process."""
    family = _kernels.SENSED_STAGES if sensed else _kernels.family_of(C)
    with compiling(f"the control kernels ({_kernels.FAMILIES[family]})"):  # (once on a machine: 10-40 s)
        return _kernels._compile_control(family)


def warm_up_all() -> None:
    """:func:`warm_up`, every law family's control callback and the kernel's Python callback:
    what a process that forks workers for runs of any kind loads first (the sweep's fork server)."""
    warm_up()
    _kernels.warm_up_stage()
    for family in range(len(_kernels.FAMILIES)):
        _kernels._compile_control(family)


def warm_up() -> None:
    """Loads the kernels every compiled run uses and the step loop (numba's cache) so the
    first run is not charged with them (the control callback itself: :func:`callback`)."""
    _kernels.warm_up()
    _reference_kernels.warm_up()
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


@contextlib.contextmanager
def timer_off():
    """MuJoCo's profiling timer off for the block, restored after (also on an exception).

    ``mjcb_time`` is a global of MuJoCo's C API that every timed section of a step reads at
    its start and end (``TM_START`` / ``TM_END``: 41 sections, so 82 calls, in an RK4 step of
    the seed's 4 point masses). The Python bindings install a default timer there (a function
    of their ``_callbacks`` module that reads the clock); ``mujoco.set_mjcb_time(None)`` leaves
    it in place, so the global of the library the bindings use (:func:`_library`) is set to
    NULL here. MuJoCo then skips the clock readings: only the durations in ``mjData.timer``
    stay 0 (their counts still grow), which formation_mj never reads, and the physics is the
    same, bit for bit. Without that library the timer is left as it is (same results, slower).
    """
    lib = _library()
    if lib is None:
        yield
        return
    slot = ctypes.c_void_p.in_dll(lib, "mjcb_time")
    saved = slot.value
    slot.value = None
    try:
        yield
    finally:
        slot.value = saved


# The arguments (names, in order) that the bindings give MuJoCo's C functions the compiled
# callback calls with other than (m, d): a changed signature is a reason, not a crash.
_SIGNATURES = {"mj_rne": ("m", "d", "flg_acc", "result"), "mj_comVel": ("m", "d")}


def _arguments(name: str) -> tuple | None:
    """The argument names of the bindings' ``mujoco.NAME`` as its signature line shows them."""
    doc = (getattr(getattr(mujoco, name, None), "__doc__", None) or "").split("\n", 1)[0]
    if not doc.startswith(f"{name}("):
        return None
    return tuple(re.findall(r"(?:\(|, )(\w+): ", doc.split(") -> ", 1)[0]))


def rne_functions() -> tuple[tuple[int, int] | None, str | None]:
    """((mj_rne, mj_comVel) addresses, None) for the compiled Mdot (RNE polarisation, as
    :mod:`formation_mj.model.terms`), or (None, the reason): each must be in the library the bindings
    use, with the signature the callback calls it with (as the bindings document it)."""
    out = []
    for name, args in _SIGNATURES.items():
        fn = function_address(name)
        if fn is None:
            return None, f"mujoco {mujoco.__version__}: {name} not found in the library the bindings use"
        if _arguments(name) != args:
            return None, (f"mujoco {mujoco.__version__}: {name} is not {name}({', '.join(args)}) "
                          f"(the bindings give {_arguments(name)})")
        out.append(fn)
    return (out[0], out[1]), None


def inertia_context(*, layout, data, M: np.ndarray, PH: np.ndarray, Ms_inv: np.ndarray, evaluated: bool,
                    holonomic: bool, mdot_fns: tuple[int, int] | None, qL_pos: np.ndarray | None) -> tuple[dict, dict]:
    """(arrays, scalars) for :func:`context` when the inertia is configuration-dependent: the
    callback then gathers M_i(q) into ``M`` (n, m, m) from ``data.M`` (MuJoCo's sparse M, through
    ``layout``'s index into it; ``data``: the plant's own, or with ``evaluated`` the evaluated
    model's, whose position pass the callback runs), Mdot by RNE polarisation in that data
    when ``mdot_fns`` (mj_rne, mj_comVel) are given, and either q_L = sum phi_i q_i into
    ``qL_pos`` (``holonomic``: constant phi in PH[0]) or phi(q), phidot into PH (with the
    (2, m, m) scratch ``phiwork`` made here)."""
    n, m = layout.n, layout.m
    index = np.where(layout.M_present, layout.M_index, -1).astype(np.int64)
    arrays = {"M": M, "msrc": data.M, "midx": index, "msinv": Ms_inv, "PH": PH, "phiwork": np.zeros((2, m, m))}
    scalars = {"inertia": _kernels.INERTIA_EVALUATED if evaluated else _kernels.INERTIA_PLANT,
               "nmsrc": data.M.size, "holo": int(holonomic), "mdot": int(mdot_fns is not None)}
    if mdot_fns is not None:
        if not evaluated:
            raise ValueError("Mdot needs an evaluated model (its own data)")
        arrays.update(mdbuf=np.zeros((n, m, m)), cbuf=np.zeros((n, m, m)), rbuf=np.zeros((8, n * m)))
        scalars.update(rne=mdot_fns[0], comvel=mdot_fns[1])
    if holonomic:
        arrays["act"] = qL_pos
    return arrays, scalars


_OFFSETS: dict = {}


def loop_layout(data) -> dict | None:
    """What :func:`formation_mj.simulation._kernels.step_loop` needs about ``data``, or None when the
    compiled loop cannot be used with this MuJoCo: ``fn`` (the address of ``mj_step``),
    ``ints`` (mjData as int32 words, up to ``time``, located by :func:`time_word`),
    ``warning`` (the word of each warning counter, by mjtWarning) and ``ncon`` (the word of the
    contact count), each found by writing sentinels and requiring one match."""
    fn = function_address("mj_step")
    word = time_word()[0]
    if fn is None or word is None:
        return None
    ints = np.ctypeslib.as_array((ctypes.c_int32 * (2 * word)).from_address(data._address))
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


class NativeClock:
    """The step clock of the compiled callback: the step, boundary and row live in its context
    C; the reference (and disturbance) chunk is loaded here when a step leaves it. ``keep``:
    the arrays C points into, alive as long as the clock."""

    def __init__(self, C: np.ndarray, refs, dist, *, keep: dict):
        self.context, self.refs, self.dist, self.chunk, self.keep = C, refs, dist, refs.chunk, keep

    def load(self, step: int) -> None:
        self.refs.load(step)
        if self.dist is not None:
            self.dist.table.load(step)
        self.context[S["base"]] = step

    def before_step(self, k: int, row: int) -> None:
        C, slot = self.context, S
        if k - C[slot["base"]] >= self.chunk:
            self.load(k)
        C[slot["step"]] = k
        C[slot["boundary"]] = 1
        C[slot["row"]] = row

    def step_now(self) -> int:
        return int(self.context[S["step"]])
