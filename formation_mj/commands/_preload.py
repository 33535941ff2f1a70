"""Imported by the sweep pool's fork server (:mod:`formation_mj.commands.sweep`): everything a job needs,
and the compiled kernels loaded from numba's cache, so that forked workers start warm."""

from .. import _gl  # noqa: F401  (before mujoco: MUJOCO_GL)
from ..simulation import _native, runner  # noqa: F401  (not sweep: it imports this module)
from ..sinks import metrics  # noqa: F401  (not sweep: it imports this module)

_native.warm_up_all()
