"""mmpc.nmpc: the NMPC of eq. (15) as a pure library (no transport).

    from mmpc.nmpc import Nmpc, NmpcConfig, MeasuredState
    nmpc = Nmpc(robot, NmpcConfig(backend="rti"))     # or "ipopt", the paper's solver
    result = nmpc.solve(MeasuredState(base_pose, q, p_world_ee, R_world_ee), (p_ref, R_ref))

Modules: ``config`` (NmpcConfig), ``ocp`` (the problem, eqs. 13-15), ``backends`` (IPOPT and
the real-time iteration on HPIPM), ``codegen`` (compile-once cache), ``half_turn`` (the
first guess for references a half turn away), ``controller`` (Nmpc: warm start, fallbacks,
the U check), ``closed_loop`` (the in-process kinematic plant and scenario runner).
"""
from mmpc.nmpc.config import BACKENDS, NmpcConfig

__all__ = ["Nmpc", "NmpcConfig", "MeasuredState", "Reference", "Preview", "NmpcResult", "Fallback", "Status", "BACKENDS"]


def __getattr__(name):  # the solver stack (casadi, pinocchio) loads only when used
    if name in ("Nmpc", "MeasuredState", "Reference", "Preview", "NmpcResult", "Fallback"):
        from mmpc.nmpc import controller

        return getattr(controller, name)
    if name == "Status":
        from mmpc.nmpc.backends import Status

        return Status
    raise AttributeError(f"module 'mmpc.nmpc' has no attribute {name!r}")
