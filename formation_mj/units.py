"""The units of what a run reports, from the agents' joint types (``AgentInfo.joint_types``,
one per DOF in qpos order): a slide joint's coordinate is in m and its force in N, a hinge's in
rad and N m. Agents with both get both ("m or rad"). Plain Python, below the sinks and the
commands: ``run``'s figure and console table and ``compare``'s table and figure share it.
"""

from __future__ import annotations

_POSITION = {"slide": "m", "hinge": "rad"}
_FORCE = {"slide": "N", "hinge": "N m"}
_RATE = {"slide": "m/s", "hinge": "rad/s"}
_INERTIA = {"slide": "kg", "hinge": "kg m^2"}


def _pick(joint_types, table: dict) -> str:
    """The units of ``table`` the joint types use, slide's first, joined by "or"; slide's when
    there are none (the point masses' units, as before joint types were consulted)."""
    kinds = set(joint_types)
    found = [unit for kind, unit in table.items() if kind in kinds]
    return " or ".join(found) if found else table["slide"]


def position_unit(joint_types) -> str:
    """The unit of q, e = q_a - q_a^d and e_q = q - q^d: "m", "rad" or "m or rad"."""
    return _pick(joint_types, _POSITION)


def force_unit(joint_types) -> str:
    """The unit of the inputs T_i and T_a: "N", "N m" or "N or N m"."""
    return _pick(joint_types, _FORCE)


def rate_unit(joint_types) -> str:
    """The unit of q̇ and of the sliding variable s = ė + λe: "m/s", "rad/s" or both."""
    return _pick(joint_types, _RATE)


def inertia_unit(joint_types) -> str:
    """The unit of the joint-space inertia M (its entries, eigenvalues): "kg", "kg m^2" or
    "kg or kg m^2" (agents with both: M mixes them)."""
    return _pick(joint_types, _INERTIA)


def dof_position_units(joint_types) -> tuple[str, ...]:
    """Each DOF's coordinate unit ("m" or "rad"), in the order of ``joint_types``."""
    return tuple(_pick((k,), _POSITION) for k in joint_types)


def units_line(joint_types, *, tv: str = "TV(T) per s") -> str:
    """The console tables' units line (``run``'s, ``compare``'s), for the agents' joint types;
    ``tv`` names the total-variation row the table has. None (joint types unknown): the line
    for agents with both kinds, every unit named."""
    kinds = {"slide", "hinge"} if joint_types is None else set(joint_types)
    if kinds == {"hinge"}:
        return f"  (errors in rad, s = edot + lambda e in rad/s; effort in (N m)^2 s, {tv} in N m/s)"
    tail = "; for hinge DOFs rad, rad/s, (N m)^2 s, N m/s)" if "hinge" in kinds else ")"
    return f"  (errors in m, s = edot + lambda e in m/s; effort in N^2 s, {tv} in N/s" + tail
