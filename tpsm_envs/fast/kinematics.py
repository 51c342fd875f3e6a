"""Compiled robot kinematics: planar 3R chains and modified-DH chains (PUMA-762).

The same formulas as :mod:`tpsm_envs.kinematics` (the reference), written as
loops over preallocated arrays. Robot ``c`` reads its data from the flat
geometry array ``geo`` (layout in :mod:`tpsm_envs.fast.layout`) and its joints
from ``q[j0:j0 + 3]`` (planar) or ``q[j0:j0 + 6]`` (PUMA).
"""

from __future__ import annotations

import math

from tpsm_envs.fast._jit import kernel
from tpsm_envs.fast.layout import PL_BASE, PL_LINKS, PU_BASE, PU_DH, PU_TOOL

__all__ = ["dh_chain", "planar_chain", "tool_axis_jacobian"]


@kernel
def planar_chain(geo, c, q, j0, pts, pjac):
    """Link-end points and Jacobians of planar 3R robot c, eqs. (45)-(46).

    Args:
        geo: Planar geometry, shape (G,).
        c: Robot index (0 or 1).
        q: Joint angles of the system, shape (n,), [rad].
        j0: Index of the robot's first joint in q.
        pts: Output points, rows ``3c:3c + 3`` of shape (6, 2), [m].
        pjac: Output ``d(point_i)/dq``, rows ``3c:3c + 3`` of shape (6, 2, n),
            columns ``j0:j0 + 3`` written (the rest stays zero), [m/rad].
    """
    bx = geo[PL_BASE + 3 * c]
    by = geo[PL_BASE + 3 * c + 1]
    th0 = geo[PL_BASE + 3 * c + 2]
    row0 = 3 * c
    qsum = 0.0
    cx = 0.0
    cy = 0.0
    for i in range(3):
        qsum += q[j0 + i]
        th = th0 + qsum
        li = geo[PL_LINKS + 3 * c + i]
        cx += li * math.cos(th)
        cy += li * math.sin(th)
        # Without the base for the Jacobian; the base is added at the end.
        pts[row0 + i, 0] = cx
        pts[row0 + i, 1] = cy
    for j in range(3):
        jx = 0.0 if j == 0 else pts[row0 + j - 1, 0]
        jy = 0.0 if j == 0 else pts[row0 + j - 1, 1]
        for i in range(j, 3):
            pjac[row0 + i, 0, j0 + j] = -(pts[row0 + i, 1] - jy)
            pjac[row0 + i, 1, j0 + j] = pts[row0 + i, 0] - jx
    for i in range(3):
        pts[row0 + i, 0] = bx + pts[row0 + i, 0]
        pts[row0 + i, 1] = by + pts[row0 + i, 1]


@kernel
def _compose(t, geo, k, out):
    """``out = t @ X`` for 3x4 tops of homogeneous transforms (``X`` at ``geo[k:k + 12]``)."""
    for r in range(3):
        a0 = t[r, 0]
        a1 = t[r, 1]
        a2 = t[r, 2]
        for col in range(4):
            acc = a0 * geo[k + col] + a1 * geo[k + 4 + col] + a2 * geo[k + 8 + col]
            out[r, col] = acc + t[r, 3] if col == 3 else acc


@kernel
def dh_chain(geo, c, q, j0, frames, tool, rpy, jpos, jrpy):
    """Tool pose and analytic Jacobian of modified-DH robot c (NOTES; Craig eq. 3.6).

    ``T_i = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(q_i + offset_i) Tz(d_i)``, frames
    ``base T_1 ... T_6``, tool ``T_6 tool``; RPY angles with
    ``R = Rz(alpha) Ry(beta) Rx(gamma)`` and ``d(rpy)/dt = E(rpy)^-1 omega``.

    Args:
        geo: PUMA geometry, shape (G,).
        c: Robot index (0 or 1).
        q: Joint angles of the system, shape (n,), [rad].
        j0: Index of the robot's first joint in q.
        frames: Output joint frames (3x4 tops), ``frames[c]`` of shape (2, 6, 3, 4).
        tool: Output tool frame, ``tool[c]`` of shape (2, 3, 4); position [m].
        rpy: Output ``(alpha, beta, gamma)``, ``rpy[c]`` of shape (2, 3), [rad].
        jpos: Output position Jacobian, ``jpos[c]`` of shape (2, 3, 6), [m/rad].
        jrpy: Output RPY Jacobian, ``jrpy[c]`` of shape (2, 3, 6), [1].
    """
    fr = frames[c]
    prev = fr[5]  # scratch for the base until frame 6 is written
    base = PU_BASE + 12 * c
    for r in range(3):
        for col in range(4):
            prev[r, col] = geo[base + 4 * r + col]
    for i in range(6):
        k = PU_DH + 30 * c + 5 * i
        ca, sa, a, d = geo[k], geo[k + 1], geo[k + 2], geo[k + 3]
        th = q[j0 + i] + geo[k + 4]
        ct, st = math.cos(th), math.sin(th)
        m00, m01, m02, m03 = ct, -st, 0.0, a
        m10, m11, m12, m13 = st * ca, ct * ca, -sa, -sa * d
        m20, m21, m22, m23 = st * sa, ct * sa, ca, ca * d
        src = prev if i == 0 else fr[i - 1]
        link = fr[i]
        for r in range(3):
            a0 = src[r, 0]
            a1 = src[r, 1]
            a2 = src[r, 2]
            a3 = src[r, 3]
            c0 = a0 * m00 + a1 * m10 + a2 * m20
            c1 = a0 * m01 + a1 * m11 + a2 * m21
            c2 = a0 * m02 + a1 * m12 + a2 * m22
            c3 = a0 * m03 + a1 * m13 + a2 * m23 + a3
            link[r, 0] = c0
            link[r, 1] = c1
            link[r, 2] = c2
            link[r, 3] = c3
    tl = tool[c]
    _compose(fr[5], geo, PU_TOOL + 12 * c, tl)
    # Roll-pitch-yaw of R = Rz(alpha) Ry(beta) Rx(gamma): R[:, 0] = (ca cb, sa cb, -sb),
    # so cos and sin of alpha and beta follow from R without evaluating them again.
    cb = math.hypot(tl[0, 0], tl[1, 0])
    rpy[c, 0] = math.atan2(tl[1, 0], tl[0, 0])
    rpy[c, 1] = math.atan2(-tl[2, 0], cb)
    rpy[c, 2] = math.atan2(tl[2, 1], tl[2, 2])
    ca, sa, sb = tl[0, 0] / cb, tl[1, 0] / cb, -tl[2, 0]
    for j in range(6):
        zx, zy, zz = fr[j, 0, 2], fr[j, 1, 2], fr[j, 2, 2]
        rx = tl[0, 3] - fr[j, 0, 3]
        ry = tl[1, 3] - fr[j, 1, 3]
        rz = tl[2, 3] - fr[j, 2, 3]
        jpos[c, 0, j] = zy * rz - zz * ry
        jpos[c, 1, j] = zz * rx - zx * rz
        jpos[c, 2, j] = zx * ry - zy * rx
        # omega = E(rpy) d(rpy)/dt solved in closed form (E of rotations.rpy_rate_matrix).
        gd = (ca * zx + sa * zy) / cb
        jrpy[c, 0, j] = zz + sb * gd
        jrpy[c, 1, j] = -sa * zx + ca * zy
        jrpy[c, 2, j] = gd


@kernel
def tool_axis_jacobian(frames, tool, c, k, j0, out):
    """Jacobian of tool axis k (0: u, 1: v, 2: w) of robot c: ``d(axis)/dq_j = z_j x axis``.

    Args:
        frames, tool: As filled by :func:`dh_chain`.
        c: Robot index; k: axis index.
        j0: Index of the robot's first joint in q.
        out: Output, shape (3, n); columns ``j0:j0 + 6`` written.
    """
    ax, ay, az = tool[c, 0, k], tool[c, 1, k], tool[c, 2, k]
    for j in range(6):
        zx, zy, zz = frames[c, j, 0, 2], frames[c, j, 1, 2], frames[c, j, 2, 2]
        out[0, j0 + j] = zy * az - zz * ay
        out[1, j0 + j] = zz * ax - zx * az
        out[2, j0 + j] = zx * ay - zy * ax
