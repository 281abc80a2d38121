"""The UR5e's description: its DH table, joint names and home pose, the URDF shipped with the
package, and the pytorch-kinematics chain built from that URDF with float64 joint origins."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from importlib import resources
from typing import Any

import numpy as np
import torch

__all__ = ["UR5E_DH", "JOINT_NAMES", "HOME", "urdf_text"]


# Universal Robots' published standard DH parameters of the UR5e (metres, radians); theta offsets 0.
UR5E_DH = {
    "d": (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996),
    "a": (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
    "alpha": (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0),
}
JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
# A common UR "home" pose (tool pointing down, elbow up); the default IK seed picks the branch nearest to it.
HOME = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)


def urdf_text() -> str:
    """The UR5e URDF shipped with the package (``tlfsd_torch/kinematics/ur5e.urdf``), as a string."""
    return resources.files("tlfsd_torch.kinematics").joinpath("ur5e.urdf").read_text(encoding="utf-8")


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF ``rpy`` -> rotation ``Rz(yaw) Ry(pitch) Rx(roll)``, in float64."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _urdf_joint_origins(text: str) -> dict[str, np.ndarray]:
    """Joint name -> its ``<origin>`` as a float64 4x4 matrix, parsed from the URDF ourselves.

    pytorch-kinematics 0.10 builds joint origins in float32 (``cos(pi/2)`` = -4.4e-8, i.e. ~6e-8 m
    of error at the tool); we rebuild them in float64 from the same text.
    """
    out = {}
    for j in ET.fromstring(text).iter("joint"):
        o = j.find("origin")
        xyz = np.array([float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()])
        rpy = np.array([float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()])
        m = np.eye(4)
        m[:3, :3] = _rpy_matrix(rpy)
        m[:3, 3] = xyz
        out[j.get("name")] = m
    return out


def _rz4(q: float) -> np.ndarray:
    """Rotation by ``q`` (rad) about z as a float64 4x4 transform."""
    m = np.eye(4)
    c, s = math.cos(q), math.sin(q)
    m[:2, :2] = [[c, -s], [s, c]]
    return m


# build_chain serves UR5e and is not part of tlfsd_torch.kinematics' API.
def build_chain(urdf: str, base_frame: str, dtype: torch.dtype, device: torch.device) -> Any:
    """The pytorch-kinematics ``SerialChain`` ``base_frame`` -> ``tool0`` of ``urdf``, with float64 joint
    origins from :func:`_urdf_joint_origins`, in ``dtype`` on ``device``.

    Raises :class:`ImportError` naming the ``kinematics`` extra when pytorch-kinematics is missing, and
    :class:`RuntimeError` when its FK disagrees with the float64 origins (an unsupported version).
    """
    try:
        import pytorch_kinematics as pk
        import pytorch_kinematics.transforms as tf
    except ImportError as e:  # optional dependency
        raise ImportError(
            "tlfsd_torch.kinematics needs pytorch-kinematics: pip install 'tlfsd_torch[kinematics]'"
        ) from e
    chain32 = pk.build_serial_chain_from_urdf(urdf, "tool0", base_frame)
    origins = _urdf_joint_origins(urdf)
    # Replace the float32 offsets that pytorch-kinematics parsed by float64 ones from our own parse,
    # then let SerialChain recompute its precomputed tables from the patched frames.
    for name in chain32.get_frame_names(exclude_fixed=False):
        fr = chain32.find_frame(name)
        fr.link.offset = None  # our links carry no origin
        if fr.joint.name in origins and name != base_frame:
            m = torch.tensor(origins[fr.joint.name], dtype=torch.float64)
            fr.joint.offset = tf.Transform3d(matrix=m.unsqueeze(0))
        else:
            fr.joint.offset = None
        fr.joint.axis = fr.joint.axis.to(torch.float64)
    chain = pk.SerialChain(chain32, "tool0", dtype=torch.float64)
    chain = chain.to(dtype=dtype, device=device)
    names = tuple(chain.get_joint_parameter_names())
    if names != JOINT_NAMES:
        raise RuntimeError(f"unexpected joint order {names} in the UR5e chain")
    # Guard against a pytorch-kinematics version that ignores the patched offsets: compare its FK
    # with the plain product of our float64 origins at a fixed configuration.
    q = torch.tensor([0.3, -1.1, 1.4, -0.7, 0.9, 2.1], dtype=torch.float64)
    T = np.eye(4)
    for jname, qi in zip(JOINT_NAMES, q.tolist(), strict=True):
        T = T @ origins[jname] @ _rz4(qi)
    T = T @ origins["wrist_3-tool0_fixed_joint"]
    if base_frame == "base_link":
        T = origins["base_link-base_fixed_joint"] @ T
    got = chain.forward_kinematics(q.to(device, dtype).unsqueeze(0)).get_matrix()[0].cpu().double()
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    if not np.allclose(got.numpy(), T, atol=tol, rtol=0):
        raise RuntimeError("pytorch-kinematics FK disagrees with the URDF's float64 offsets; unsupported version?")
    return chain
