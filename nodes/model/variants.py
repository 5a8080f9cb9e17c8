"""The robot's named variants and where their URDFs live (the one place that knows the names).

- ``paper``: the geometry the paper's numbers imply, J1 0.509 m above the ground (default).
- ``pedestal``: the Waterloo robot's real mount, J1 about 0.745 m above the ground.

Each variant has a fixed-base URDF (``base_link`` is the root; the base pose is applied by
the caller) and a planar one for the simulator (``world`` -> prismatic x -> prismatic y ->
yaw -> ``base_link``). Both are written by ``python -m mmpc.tools.urdf_gen``.
"""
from __future__ import annotations

from pathlib import Path

from mmpc.errors import ModelError
from mmpc.paths import URDF_DIR

VARIANTS: tuple[str, ...] = ("paper", "pedestal")
DEFAULT_VARIANT = "paper"


def check_variant(variant: str) -> str:
    """Return ``variant`` if known, else raise ModelError naming the known ones."""
    if variant not in VARIANTS:
        raise ModelError(f"unknown robot variant {variant!r}: expected one of {', '.join(VARIANTS)}")
    return variant


def urdf_filename(variant: str = DEFAULT_VARIANT, planar: bool = False) -> str:
    """``mmpc.urdf``, ``mmpc_planar.urdf``, ``mmpc_pedestal.urdf``, ``mmpc_pedestal_planar.urdf``."""
    check_variant(variant)
    stem = "mmpc" if variant == "paper" else f"mmpc_{variant}"
    return f"{stem}_planar.urdf" if planar else f"{stem}.urdf"


def urdf_path(variant: str = DEFAULT_VARIANT, planar: bool = False) -> Path:
    """Path of the checked-in URDF of ``variant`` (planar: with the base's x, y, yaw joints)."""
    return URDF_DIR / urdf_filename(variant, planar)


def srdf_filename(variant: str = DEFAULT_VARIANT) -> str:
    """``mmpc.srdf``, ``mmpc_pedestal.srdf``: the pairs of links never checked for contact."""
    return urdf_filename(variant).replace(".urdf", ".srdf")


def srdf_path(variant: str = DEFAULT_VARIANT) -> Path:
    """Path of the checked-in SRDF of ``variant`` (written by ``python -m mmpc.tools.urdf_gen``)."""
    return URDF_DIR / srdf_filename(variant)
