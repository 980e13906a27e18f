"""Compiled per-tick kernels (``numba.njit(cache=True)``, issue 18).

Each kernel replaces one NumPy expression of the tick and is checked against it, kept as the
reference, in ``tests/test_tick_equivalence.py`` (1e-12 relative on recorded ticks). The kernels only
write into preallocated arrays the caller owns: no state lives here. Compiled machine code is cached
next to this file (``__pycache__``) on first use, so only the first process after an install compiles.

- :func:`log3` / :func:`rotation_error3`, :func:`clamp_norm3`: ``pin.log3`` (``geometry.rotation_error``)
  and :func:`controller.geometry.clamp_norm` on 3-vectors, called from the kernels below (the tick
  does not call them from Python).
- :func:`retargeting_qp_data`: the per-tick data of the retargeting QP (:meth:`RetargetingQP.build`).
- :func:`controller_qp_data`: the per-tick data of the SEIKO Controller's QP (:meth:`SeikoController.step`).

Compile cost (numba 0.68, this 2-core VM while loaded, stall-probe chunk 1–2 ms): the first process
after an install compiles ≈ 30 s (retargeting) + ≈ 16 s (controller); later processes load the cache,
but numba's first call still costs ≈ 2.5 s (docs/benchmarks.md, 2026-12-24).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def log3(R: np.ndarray, out: np.ndarray) -> None:
    """``out = log(R)`` (rad): the axis-angle vector of a rotation matrix, as Pinocchio's ``log3``.

    θ = acos((tr R − 1)/2) clamped to [0, π]; below π − 10⁻² the antisymmetric part times
    θ/(2 sin θ) (½ when θ = 0); nearer π (ill-conditioned there) the axis from the symmetric part.
    """
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = 0.5 * (tr - 1.0)
    if c >= 1.0:
        theta = 0.0
    elif c <= -1.0:
        theta = math.pi
    else:
        theta = math.acos(c)
    if theta >= math.pi - 1e-2:
        # near π: the axis from the symmetric part (R + Rᵀ)/2 − cos θ I = (1 − cos θ) a aᵀ, its largest
        # diagonal entry first; its sign and θ = atan2(sin θ, cos θ) from the antisymmetric part
        w0, w1, w2 = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
        theta = math.atan2(0.5 * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2), c)
        d = 1.0 - c
        i = 0
        if R[1, 1] > R[i, i]:
            i = 1
        if R[2, 2] > R[i, i]:
            i = 2
        ai = math.sqrt(max(R[i, i] - c, 0.0) / d)
        for j in range(3):
            out[j] = ai if j == i else 0.5 * (R[i, j] + R[j, i]) / (d * ai)
        if out[0] * w0 + out[1] * w1 + out[2] * w2 < 0.0:
            theta = -theta
        out[0] *= theta
        out[1] *= theta
        out[2] *= theta
    else:
        t = 0.5 * theta / math.sin(theta) if theta > 1e-8 else 0.5
        out[0] = t * (R[2, 1] - R[1, 2])
        out[1] = t * (R[0, 2] - R[2, 0])
        out[2] = t * (R[1, 0] - R[0, 1])


@njit(cache=True)
def rotation_error3(R_target: np.ndarray, R: np.ndarray, work: np.ndarray, out: np.ndarray) -> None:
    """``out = log(R_target Rᵀ)`` (rad, world frame); ``work`` is a 3×3 scratch matrix."""
    for i in range(3):
        for j in range(3):
            work[i, j] = R_target[i, 0] * R[j, 0] + R_target[i, 1] * R[j, 1] + R_target[i, 2] * R[j, 2]
    log3(work, out)


@njit(cache=True)
def clamp_norm3(v: np.ndarray, radius: float, sign: float, out: np.ndarray) -> None:
    """``out = sign · clamp_norm(v, radius)`` for a 3-vector ``v`` (any unit; ``out`` may be ``v``).

    Same cases as :func:`controller.geometry.clamp_norm`: within the radius (or zero) unchanged; an
    overflowing or infinite norm keeps the direction (the infinite components' signs); NaN stays NaN.
    """
    x0, x1, x2 = v[0], v[1], v[2]
    n = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if n <= radius or n == 0.0:
        s = sign
    elif math.isfinite(n):
        s = sign * (radius / n)
    else:
        big = max(abs(x0), abs(x1), abs(x2))
        if math.isnan(x0) or math.isnan(x1) or math.isnan(x2):
            out[0] = out[1] = out[2] = math.nan
            return
        if math.isinf(big):
            x0 = (1.0 if x0 > 0 else -1.0) if math.isinf(x0) else 0.0
            x1 = (1.0 if x1 > 0 else -1.0) if math.isinf(x1) else 0.0
            x2 = (1.0 if x2 > 0 else -1.0) if math.isinf(x2) else 0.0
        else:
            x0, x1, x2 = x0 / big, x1 / big, x2 / big
        s = sign * (radius / math.sqrt(x0 * x0 + x1 * x1 + x2 * x2))
    out[0], out[1], out[2] = x0 * s, x1 * s, x2 * s


@njit(cache=True)
def _maximum(a: float, b: float) -> float:
    """``np.maximum`` on two floats (NaN propagates)."""
    return a if a >= b or a != a else b


@njit(cache=True)
def _minimum(a: float, b: float) -> float:
    """``np.minimum`` on two floats (NaN propagates)."""
    return a if a <= b or a != a else b


@njit(cache=True)
def retargeting_qp_data(dt, F, dF_dq, dF_dlam_T, q, lam, q_ref,
                        jacobians, positions, rotations, target_positions, target_rotations,
                        in_contact, layout, pose_clamp, joint_consts, H0, cost_w, polytope_all, polytope_offset,
                        free_rows, wrench_weight, wrench_target,
                        H, g, A, b, C, l, u, l_box, u_box, rows, c, WM, HM, gM, work):
    """The retargeting QP's per-tick data (paper eq. 9), written in place; what
    :meth:`controller.retargeting.RetargetingQP.build` computed with NumPy (kept in the tests).

    Inputs: ``dt`` (s); the equilibrium model at the state: ``F`` (nv; N, N·m), ``dF_dq`` (nv × nv),
    ``dF_dlam_T`` (m × nv, ∂F/∂λ transposed); postures ``q``, ``q_ref`` (nq), stacked wrenches ``lam``
    (m); per effector (config order, tuples): LWA Jacobian (6 × nv), world position (m) and rotation,
    target position and rotation (the frozen pose in contact, else the processed command);
    ``in_contact`` (bool per effector); ``layout`` (int, per effector: is a plane, first wrench
    component, first polytope row of C); ``pose_clamp`` (per effector: m, rad); ``joint_consts``
    (6 × n: torque limit N·m, position lower/upper rad, velocity limit rad/s, posture clamp rad,
    posture weight); the structure blocks written at a contact change (``H0``, ``cost_w``, the
    block-diagonal polytopes and offsets, ``free_rows``, wrench-target weights and targets).

    Outputs (the QP): ``H, g, A, b, C, l, u, l_box, u_box``; ``rows`` (stacked [∂F/∂(q, λ); pose rows],
    rows × nx) and ``c`` (their right-hand sides) as build kept them. ``WM, HM, gM, work``: scratch.
    Returns the number of stacked rows used (``r``).
    """
    nv = F.shape[0]
    n = nv - 6
    m = lam.shape[0]
    nx = nv + m
    # A_full = rows[:nv] = [∂F/∂q, ∂F/∂λ]
    for i in range(nv):
        for j in range(nv):
            rows[i, j] = dF_dq[i, j]
        for j in range(m):
            rows[i, nv + j] = dF_dlam_T[j, i]
    # (9g) base equilibrium; (9j) torque limits at the predicted state; (9d) c[:n] = F_j
    for i in range(6):
        for j in range(nx):
            A[i, j] = rows[i, j]
        b[i] = -F[i]
    for i in range(n):
        for j in range(nx):
            C[i, j] = rows[6 + i, j]
        Fj = F[6 + i]
        l[i] = (-joint_consts[0, i] - Fj) / dt
        u[i] = (joint_consts[0, i] - Fj) / dt
        c[i] = Fj
    r = nv
    e = work[0, :3]
    e2 = work[1, :3]
    W3 = work[2:5, :3]
    for k in range(len(jacobians)):
        J = jacobians[k]
        p = positions[k]
        R = rotations[k]
        tp = target_positions[k]
        tR = target_rotations[k]
        plane = layout[k, 0] == 1
        row = 6 + layout[k, 1]
        if in_contact[k]:
            # (9h) the contact stays at its frozen pose: J v = [e_p; e_R]/dt
            rotation_error3(tR, R, W3, e)
            if plane:
                for i in range(6):
                    for j in range(nv):
                        A[row + i, j] = J[i, j]
                for i in range(3):
                    b[row + i] = tp[i] - p[i]
                    b[row + 3 + i] = e[i]
            else:
                for i in range(3):
                    for j in range(nv):
                        A[row + i, j] = J[i, j]
                        rows[r + i, j] = J[3 + i, j]   # soft orientation: ‖J_ang v − clamp(e_R)/dt‖²
                    b[row + i] = tp[i] - p[i]
                clamp_norm3(e, pose_clamp[k, 1], -1.0, e2)
                for i in range(3):
                    c[r - 6 + i] = e2[i]
                r += 3
        else:
            # free effector: ‖J v − [clamp(e_p); clamp(e_R)]/dt‖²_W toward the processed target (9b)
            for i in range(6):
                for j in range(nv):
                    rows[r + i, j] = J[i, j]
            for i in range(3):
                e[i] = tp[i] - p[i]
            clamp_norm3(e, pose_clamp[k, 0], -1.0, e2)
            for i in range(3):
                c[r - 6 + i] = e2[i]
            rotation_error3(tR, R, W3, e)
            clamp_norm3(e, pose_clamp[k, 1], -1.0, e2)
            for i in range(3):
                c[r - 3 + i] = e2[i]
            r += 6
    for i in range(b.shape[0]):
        b[i] /= dt
    # (9f) step regularisation, (9c) reference posture
    for i in range(nx):
        for j in range(nx):
            H[i, j] = H0[i, j]
        g[i] = 0.0
    for i in range(n):
        pc = joint_consts[4, i]
        err = _minimum(_maximum(q_ref[7 + i] - q[7 + i], -pc), pc)
        g[6 + i] = -joint_consts[5, i] * err / dt
    # stacked costs ‖M x + c/dt‖²_w, M = rows[6:r]: H += Mᵀ (w M), g += (w M)ᵀ c/dt
    k_rows = r - 6
    for i in range(k_rows):
        c[i] /= dt
        w = cost_w[i]
        for j in range(nx):
            WM[i, j] = w * rows[6 + i, j]
    M = rows[6:r]
    np.dot(M.T, WM[:k_rows], HM)
    np.dot(WM[:k_rows].T, c[:k_rows], gM)
    for i in range(nx):
        for j in range(nx):
            H[i, j] += HM[i, j]
        g[i] += gM[i]
    # (9e) ‖λ̇ − (λ_target − λ)/dt‖²_w on the λ̇ diagonal
    for j in range(m):
        H[nv + j, nv + j] += wrench_weight[j]
        g[nv + j] -= wrench_weight[j] * (wrench_target[j] - lam[j]) / dt
    # (9k) polytopes at the predicted wrench: C λ̇ ≥ −(C λ + c)/dt; free effectors' rows in [−1, 1]
    for i in range(polytope_all.shape[0]):
        s = 0.0
        for j in range(m):
            s += polytope_all[i, j] * lam[j]
        l[n + i] = -1.0 if free_rows[n + i] else -(s + polytope_offset[i]) / dt
    # (9i, 9l) joint positions and velocities as box bounds on v
    for i in range(n):
        qj = q[7 + i]
        vl = joint_consts[3, i]
        l_box[6 + i] = _minimum(_maximum(-vl, (joint_consts[1, i] - qj) / dt), 0.0)
        u_box[6 + i] = _maximum(_minimum(vl, (joint_consts[2, i] - qj) / dt), 0.0)
    return r


@njit(cache=True)
def controller_qp_data(dt, K, K_inv, q_desired, offset, q, G, dF_dq, dF_dlam_T, target_rates, torque_bound,
                       wrench_weight, H_diag0, row_weights, jacobians, positions, rotations,
                       target_positions, target_rotations, mode, layout, w_dt, consts,
                       A_j, S, WS, z, H, g, A, b, C, l, u, r, off, theta, tau, work):
    """The SEIKO Controller's QP data (paper eq. 11), written in place; what
    :meth:`controller.seiko_controller.SeikoController.step` computed with NumPy (kept in the tests).

    Inputs: ``dt`` (s); joint stiffness ``K`` (N·m/rad) and ``1/K``; ``q_desired``, ``q`` (the flexible
    posture q̃) (nq); command offset ``offset`` δ (n, rad); the equilibrium model at q̃: ``G`` (F, nv),
    ``dF_dq`` (nv × nv), ``dF_dlam_T`` (m × nv); ``target_rates`` Δλ_effort/dt (m); ``torque_bound``
    τ̃max (n, N·m); ``wrench_weight`` (m), ``H_diag0`` (nx), ``row_weights`` (one per stacked row);
    per effector (tuples, config order): LWA Jacobian, world position and rotation, target position
    and rotation (frozen pose in contact, retargeted pose when free with a target); ``mode`` (0 free
    without target, 1 free with target, 2 enabled contact); ``layout`` (is a plane, first wrench
    component, first stacked row); ``w_dt`` (−w/dt per pose row, 6 per effector); ``consts`` = [position
    lower (rad), upper (rad)] (2 × n) then ``[w_rate, w_offset, δmax]`` in ``consts[2, :3]``.

    Outputs: ``A_j`` (n × nx), stacked rows ``S`` and weighted ``WS``, right-hand sides ``z``, the QP
    ``H, g, A, b, C, l, u``, and ``r`` = K⁻¹ G_j/dt (rad/s), ``off`` = δ + dt r (rad), ``θ`` (rad),
    ``τ`` (N·m) for the integration after the solve. ``work``: 5 × 3 scratch. Returns the rows used.
    """
    nv = G.shape[0]
    n = nv - 6
    m = target_rates.shape[0]
    nx = nv + m
    w_rate, w_off, off_max = consts[2, 0], consts[2, 1], consts[2, 2]
    for i in range(n):
        theta[i] = q_desired[7 + i] + offset[i]                    # θ = q^d_j + δ
        tau[i] = K[i] * (theta[i] - q[7 + i])                      # τ = K (θ − q̃_j)
        Gj = G[6 + i] - tau[i]
        for j in range(nv):
            A_j[i, j] = dF_dq[6 + i, j]
        for j in range(m):
            A_j[i, nv + j] = dF_dlam_T[j, 6 + i]
        A_j[i, 6 + i] += K[i]
        for j in range(nx):
            S[i, j] = K_inv[i] * A_j[i, j]                         # M = K⁻¹ A_j
        r[i] = K_inv[i] * Gj / dt
        off[i] = offset[i] + dt * r[i]
        z[i] = w_rate * r[i]                                       # (11e)
        z[i] += (w_off * dt) * off[i]                              # (11d)
        # (11h) command limits on θ + dt δ̇ and |δ + dt δ̇| ≤ δmax; (11i) torques within ±τ̃max
        base = theta[i] + dt * r[i]
        lc = _maximum(consts[0, i] - base, -off_max - off[i])
        uc = _minimum(consts[1, i] - base, off_max - off[i])
        l[i] = _minimum(lc, uc)
        u[i] = uc
        lt = -torque_bound[i] - tau[i] - Gj
        ut = torque_bound[i] - tau[i] - Gj
        l[n + i] = _minimum(lt, ut)
        u[n + i] = ut
        for j in range(nx):
            C[i, j] = S[i, j] * dt
            C[n + i, j] = A_j[i, j] * dt
        C[n + i, 6 + i] -= dt * K[i]
    e = work[0, :3]
    W3 = work[2:5, :3]
    for i in range(6):                                             # (11f) base rows
        for j in range(nv):
            A[i, j] = dF_dq[i, j]
        for j in range(m):
            A[i, nv + j] = dF_dlam_T[j, i]
        b[i] = -G[i]
    rows = n
    for k in range(len(jacobians)):
        if mode[k] == 0:
            continue
        J = jacobians[k]
        p = positions[k]
        tp = target_positions[k]
        plane = layout[k, 0] == 1
        size = 6 if plane else 3
        if plane:
            rotation_error3(target_rotations[k], rotations[k], W3, e)
        if mode[k] == 1:                                           # (11c) free effector on X^d
            row = layout[k, 2]
            for a in range(size):
                for j in range(nv):
                    S[row + a, j] = J[a, j]
            for a in range(3):
                z[row + a] = (tp[a] - p[a]) * w_dt[k, a]
                if plane:
                    z[row + 3 + a] = e[a] * w_dt[k, 3 + a]
            rows = max(rows, row + size)
        else:                                                      # (11g) enabled contact at its frozen pose
            row = 6 + layout[k, 1]
            for a in range(size):
                for j in range(nv):
                    A[row + a, j] = J[a, j]
            for a in range(3):
                b[row + a] = tp[a] - p[a]
                if plane:
                    b[row + 3 + a] = e[a]
    for i in range(b.shape[0]):
        b[i] /= dt                                                 # the free rows' zeros stay zero
    for i in range(rows):
        w = row_weights[i]
        for j in range(nx):
            WS[i, j] = w * S[i, j]
    np.dot(S[:rows].T, WS[:rows], H)
    np.dot(S[:rows].T, z[:rows], g)
    for i in range(nx):
        H[i, i] += H_diag0[i]
    for j in range(m):
        g[nv + j] -= wrench_weight[j] * target_rates[j]
    return rows
