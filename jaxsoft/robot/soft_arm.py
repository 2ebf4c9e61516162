"""Models of the inflatable arms (Kaa, King Louie) from a parameter file.

The thesis's mass model (Eqs. 4.2-4.3): each segment i is a uniform hollow cylinder of
length ``l_L(i)`` carrying half of joint i, the link fabric, the air hoses running
through it (``m_hose = n_hoses * rho * l_L(i)``; Eq. 4.3 writes ``w_L(i)`` for the
length, which is ``l_L(i)``) and half of joint i+1. We write the result as a URDF so the
same model feeds Pinocchio (the test reference), MuJoCo and our JAX kinematics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxsoft.errors import ConfigError


@dataclass(frozen=True)
class Segment:
    """Mass properties of one segment, in the frame of the joint at its start."""

    mass: float  # kg
    com_x: float  # m along the link
    inertia_diag: tuple[float, float, float]  # kg m^2 about the com


def segment_mass_model(link_length, joint_length, joint_mass, link_mass, hoses, rho, tip_mass,
                       radius) -> list[Segment]:
    """Per-segment mass and centre of mass (thesis Eqs. 4.2-4.3).

    All inputs are length-n sequences (``rho`` and ``tip_mass`` scalars); the joint after
    the last segment is the tip payload plate, of length 0 and mass ``tip_mass``.
    """
    n = len(link_length)
    segs = []
    for i in range(n):
        lL, lJ, mJ = link_length[i], joint_length[i], joint_mass[i]
        m_hose = hoses[i] * rho * lL  # Eq. 4.3
        if i + 1 < n:
            mJn, lJn = joint_mass[i + 1] / 2.0, joint_length[i + 1]
        else:  # the tip plate is carried whole by the last segment
            mJn, lJn = tip_mass, 0.0
        m = mJ / 2.0 + link_mass[i] + m_hose + mJn
        # Eq. 4.2 (for the last segment the tip plate sits at the tip, lJn = 0).
        p = (mJ / 2.0 * lJ / 4.0 + (link_mass[i] + m_hose) * lL / 2.0 + mJn * (lL - lJn / 4.0)) / m
        r = radius[i]
        # Thin-walled hollow cylinder along x, about its own centre (Sec. 4.2.1 treats
        # links as uniform hollow cylinders); good enough for the dynamic simulation.
        ixx = m * r * r
        iyy = m * (r * r / 2.0 + lL * lL / 12.0)
        segs.append(Segment(mass=m, com_x=p, inertia_diag=(ixx, iyy, iyy)))
    return segs


def _get(params: dict, source: str, section: str, key: str, n: int | None = None):
    try:
        value = params[section][key]
    except KeyError:
        raise ConfigError(source, f"{section}.{key}", "missing") from None
    if n is not None:
        if not isinstance(value, list) or len(value) != n:
            raise ConfigError(source, f"{section}.{key}", f"expected a list of {n} numbers, got {value!r}")
    return value


def soft_arm_urdf(params: dict, source: str) -> str:
    """URDF text of a soft arm described by a parameter file (robots/kaa.toml format)."""
    axes = _get(params, source, "geometry", "joint_axes")
    n = len(axes)
    lL = _get(params, source, "geometry", "link_length_m", n)
    lJ = _get(params, source, "geometry", "joint_length_m", n)
    rad = _get(params, source, "geometry", "link_radius_m", n)
    mJ = _get(params, source, "mass_model", "joint_mass_kg", n)
    mL = _get(params, source, "mass_model", "link_mass_kg", n)
    hoses = _get(params, source, "mass_model", "hoses_per_link", n)
    rho = _get(params, source, "mass_model", "hose_density_kg_per_m")
    tip_mass = _get(params, source, "mass_model", "tip_mass_kg")
    tau = _get(params, source, "torque", "tau_max_nm", n)
    limits = soft_arm_limits(params, source)
    q_lim = np.deg2rad(limits[params.get("limits", {}).get("default", "sim")])
    segs = segment_mass_model(lL, lJ, mJ, mL, hoses, rho, tip_mass, rad)
    name = params.get("name", "soft_arm")
    out = [f'<?xml version="1.0"?>\n<robot name="{name}">', '  <link name="base"/>']
    parent, offset = "base", 0.0
    for i in range(n):
        a = np.asarray(axes[i], float)
        if a.shape != (3,) or np.linalg.norm(a) == 0:
            raise ConfigError(source, f"geometry.joint_axes[{i}]", f"expected a non-zero 3-vector, got {axes[i]!r}")
        a = a / np.linalg.norm(a)
        s = segs[i]
        out += [
            f'  <joint name="j{i + 1}" type="revolute">',
            f'    <parent link="{parent}"/><child link="link{i + 1}"/>',
            f'    <origin xyz="{offset:.9g} 0 0" rpy="0 0 0"/>',
            f'    <axis xyz="{a[0]:.9g} {a[1]:.9g} {a[2]:.9g}"/>',
            f'    <limit lower="{-q_lim[i]:.12g}" upper="{q_lim[i]:.12g}" effort="{tau[i]:.9g}" velocity="1.0"/>',
            "  </joint>",
            f'  <link name="link{i + 1}">',
            f'    <inertial><origin xyz="{s.com_x:.12g} 0 0" rpy="0 0 0"/><mass value="{s.mass:.12g}"/>',
            f'      <inertia ixx="{s.inertia_diag[0]:.12g}" iyy="{s.inertia_diag[1]:.12g}" '
            f'izz="{s.inertia_diag[2]:.12g}" ixy="0" ixz="0" iyz="0"/></inertial>',
            "  </link>",
        ]
        parent, offset = f"link{i + 1}", lL[i]
    out += [
        '  <joint name="tip_joint" type="fixed">',
        f'    <parent link="{parent}"/><child link="tip"/><origin xyz="{offset:.9g} 0 0" rpy="0 0 0"/>',
        "  </joint>",
        '  <link name="tip"/>',
        "</robot>",
    ]
    return "\n".join(out) + "\n"


def soft_arm_limits(params: dict, source: str) -> dict[str, np.ndarray]:
    """The joint-limit sets of a parameter file, symmetric, in degrees: {set name: (n,)}."""
    n = len(_get(params, source, "geometry", "joint_axes"))
    sets = {}
    for key, value in params.get("limits", {}).items():
        if key.endswith("_deg"):
            if not isinstance(value, list) or len(value) != n or not all(v > 0 for v in value):
                raise ConfigError(source, f"limits.{key}", f"expected {n} positive angles in degrees")
            sets[key[: -len("_deg")]] = np.asarray(value, float)
    if not sets:
        raise ConfigError(source, "limits", "expected at least one '<set>_deg' list")
    default = params.get("limits", {}).get("default", next(iter(sets)))
    if default not in sets:
        raise ConfigError(source, "limits.default", f"{default!r} is not one of {', '.join(sets)}")
    return sets
