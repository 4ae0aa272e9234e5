"""Velocity-level Coulomb contact of the two drive wheels, solved exactly per substep.

Reduced contact coordinates
---------------------------
Generalised velocities of one robot, body frame: ``q̇ = (u_x, u_y, ω, θ̇_R, θ̇_L)`` (CoM
velocity, yaw rate, wheel spins). With the contacts at ``(−d, ∓b)`` from the CoM the
slip velocities (contact-point velocity of the body minus wheel surface velocity) are

    a_R = u_x + b ω − r θ̇_R          (longitudinal, right wheel, index 0)
    a_L = u_x − b ω − r θ̇_L          (longitudinal, left wheel, index 1)
    c   = u_y − d ω                  (lateral, the same for both wheels)

Both lateral forces act on the same line (the axle), so the body only feels their sum
``Q = P_Ry + P_Ly``. With ``J`` the 3×5 Jacobian of ``s = (a_R, a_L, c)`` and ``M`` the
mass matrix, an impulse ``P = (P_Rx, P_Lx, Q)`` changes the slips by ``A P`` with the
constant Delassus matrix ``A = J M⁻¹ Jᵀ`` (3×3, invertible).

Coulomb friction with fixed disk radii ``R_i = μ N_i dt`` is the solution of the convex
problem  ``min_P ½ PᵀAP + Pᵀs₀``  s.t. ``|P_i| ≤ R_i`` (maximal dissipation), or in
velocities ``min_s ½(s−s₀)ᵀA⁻¹(s−s₀) + R_R|(a_R,c)| + R_L|(a_L,c)|``. Its solution has
one of four structures, enumerated exactly:

* SS, both stick: ``P = −A⁻¹ s₀``; feasible iff ``|P_Rx| ≤ R_R``, ``|P_Lx| ≤ R_L`` and
  ``|Q| ≤ √(R_R² − P_Rx²) + √(R_L² − P_Lx²)``. The (statically indeterminate) lateral
  split is proportional to each wheel's remaining lateral capacity, which is symmetric and
  keeps both wheels at the same fraction of their friction disk.
* SD_i, wheel i slides, the other sticks: then ``c = 0``, so wheel i slips purely
  longitudinally and its force is ``(−R_i sign(a_i), 0)``; the other wheel's impulse is
  linear in it. Consistent iff the SS demand ``|P_ix| > R_i`` and the sticking wheel stays
  inside its disk.
* DD, both slide: the velocity problem is smooth there; damped Newton on it (3 unknowns),
  then ``P_i = −R_i (a_i, c)/|(a_i, c)|`` exactly on the disk, opposite the slip.

Static versus kinetic friction (``μ_s ≥ μ_k``) is the stateless rule: a wheel sticks if
the impulse that keeps it stuck is within ``μ_s N dt``; a wheel that slides does so with
``μ_k N dt``. Implemented as at most three passes of the fixed-radius problem: radii
``μ_s N dt`` first, then the wheels found sliding get ``μ_k N dt`` and it is solved again.
"""
from __future__ import annotations

import numpy as np

from protocol.params import RobotParams

# Relative tolerance by which a sticking impulse may touch the disk boundary (round-off).
STICK_TOL = 1e-10
NEWTON_MAX_ITER = 40


class ContactSolver:
    """Exact velocity-level Coulomb solver for the two wheels of N identical robots."""

    def __init__(self, params: RobotParams) -> None:
        m, Iz, Iw = params.m_t, params.I_z, params.I_wy
        b, d, r = params.b, params.d, params.r
        J = np.array([[1.0, 0.0, b, -r, 0.0],
                      [1.0, 0.0, -b, 0.0, -r],
                      [0.0, 1.0, -d, 0.0, 0.0]])
        Minv = np.diag([1.0 / m, 1.0 / m, 1.0 / Iz, 1.0 / Iw, 1.0 / Iw])
        self.J = J
        self.A = J @ Minv @ J.T
        self.K = np.linalg.inv(self.A)
        A = self.A
        # SD_i: P = P_SS + (p − p_SS,i) e_i ; slip_i = beta_i (p − p_SS,i)
        self.e = []
        self.beta = []
        for i in (0, 1):
            rest = [1 - i, 2]
            Arr = A[np.ix_(rest, rest)]
            Ari = A[rest, i]
            sol = -np.linalg.solve(Arr, Ari)
            e = np.zeros(3)
            e[i] = 1.0
            e[rest] = sol
            self.e.append(e)
            self.beta.append(float(A[i, i] + A[i, rest] @ sol))
        self._Kf = [[float(v) for v in row] for row in self.K]
        self._Af = [[float(v) for v in row] for row in self.A]

    # ------------------------------------------------------------------ fixed radii
    def solve_fixed(self, a0, a1, c, R0, R1):
        """Coulomb impulses for fixed disk radii. Returns (P0x, P1x, P0y, P1y, slide0, slide1)."""
        (K00, K01, K02), (K10, K11, K12), (K20, K21, K22) = self._Kf
        p0 = -(K00 * a0 + K01 * a1 + K02 * c)
        p1 = -(K10 * a0 + K11 * a1 + K12 * c)
        q = -(K20 * a0 + K21 * a1 + K22 * c)
        R0t = R0 * (1.0 + STICK_TOL)
        R1t = R1 * (1.0 + STICK_TOL)
        ap0 = np.abs(p0)
        ap1 = np.abs(p1)
        cap0 = np.sqrt(np.maximum(R0t * R0t - p0 * p0, 0.0))
        cap1 = np.sqrt(np.maximum(R1t * R1t - p1 * p1, 0.0))
        capsum = cap0 + cap1
        ss = (ap0 <= R0t) & (ap1 <= R1t) & (np.abs(q) <= capsum)

        if ss.all():
            frac = np.divide(cap0, capsum, out=np.full_like(cap0, 0.5), where=capsum > 0)
            q0 = q * frac
            f = np.zeros(a0.shape, dtype=bool)
            return p0, p1, q0, q - q0, f, f.copy()

        # SD_0: wheel 0 slides at radius R0, wheel 1 sticks.
        e0, e1 = self.e
        dp0 = np.sign(p0) * R0 - p0
        sd0_p1 = p1 + dp0 * e0[1]
        sd0_q = q + dp0 * e0[2]
        sd0 = (ap0 > R0t) & (sd0_p1 * sd0_p1 + sd0_q * sd0_q <= R1t * R1t)
        # SD_1: wheel 1 slides at radius R1, wheel 0 sticks.
        dp1 = np.sign(p1) * R1 - p1
        sd1_p0 = p0 + dp1 * e1[0]
        sd1_q = q + dp1 * e1[2]
        sd1 = (ap1 > R1t) & (sd1_p0 * sd1_p0 + sd1_q * sd1_q <= R0t * R0t)
        both = sd0 & sd1
        if both.any():  # cannot happen for exact arithmetic (unique solution); tie-break
            take0 = ap0 * R1 >= ap1 * R0
            sd0 = sd0 & (~both | take0)
            sd1 = sd1 & (~both | ~take0)
        sd0 &= ~ss
        sd1 &= ~ss
        dd = ~(ss | sd0 | sd1)

        frac = np.divide(cap0, capsum, out=np.full_like(cap0, 0.5), where=capsum > 0)
        q0_ss = q * frac
        P0x = np.where(ss, p0, np.where(sd0, p0 + dp0, sd1_p0))
        P1x = np.where(ss, p1, np.where(sd0, sd0_p1, p1 + dp1))
        P0y = np.where(ss, q0_ss, np.where(sd0, 0.0, sd1_q))
        P1y = np.where(ss, q - q0_ss, np.where(sd0, sd0_q, 0.0))
        slide0 = sd0 | dd
        slide1 = sd1 | dd
        if dd.any():
            idx = np.flatnonzero(dd)
            d0x, d1x, d0y, d1y = self._solve_dd(a0[idx], a1[idx], c[idx], R0[idx], R1[idx],
                                                p0[idx], p1[idx], q[idx])
            P0x[idx] = d0x
            P1x[idx] = d1x
            P0y[idx] = d0y
            P1y[idx] = d1y
        return P0x, P1x, P0y, P1y, slide0, slide1

    def _solve_dd(self, a0, a1, c, R0, R1, p0, p1, q):
        """Both wheels sliding: minimise g(v) = ½(v−s₀)ᵀK(v−s₀) + R0|(v0,v2)| + R1|(v1,v2)|."""
        (K00, K01, K02), (K10, K11, K12), (K20, K21, K22) = self._Kf
        (A00, A01, A02), (A10, A11, A12), (A20, A21, A22) = self._Af
        # Initial guess: the stick impulses, lateral split evenly, scaled onto each disk.
        g0 = np.hypot(p0, 0.5 * q)
        g1 = np.hypot(p1, 0.5 * q)
        s0 = np.minimum(1.0, np.divide(R0, g0, out=np.ones_like(g0), where=g0 > 0))
        s1 = np.minimum(1.0, np.divide(R1, g1, out=np.ones_like(g1), where=g1 > 0))
        P0 = p0 * s0
        P1 = p1 * s1
        Q = 0.5 * q * (s0 + s1)
        v0 = a0 + A00 * P0 + A01 * P1 + A02 * Q
        v1 = a1 + A10 * P0 + A11 * P1 + A12 * Q
        v2 = c + A20 * P0 + A21 * P1 + A22 * Q
        scale = np.abs(a0) + np.abs(a1) + np.abs(c) + 1e-300
        tiny = 1e-300

        def objective(v0, v1, v2):
            d0, d1, d2 = v0 - a0, v1 - a1, v2 - c
            quad = (K00 * d0 * d0 + K11 * d1 * d1 + K22 * d2 * d2
                    + 2.0 * (K01 * d0 * d1 + K02 * d0 * d2 + K12 * d1 * d2))
            return 0.5 * quad + R0 * np.hypot(v0, v2) + R1 * np.hypot(v1, v2)

        active = np.ones(a0.shape, dtype=bool)
        for _ in range(NEWTON_MAX_ITER):
            d0, d1, d2 = v0 - a0, v1 - a1, v2 - c
            n0 = np.maximum(np.hypot(v0, v2), tiny)
            n1 = np.maximum(np.hypot(v1, v2), tiny)
            w0x, w0y = v0 / n0, v2 / n0
            w1x, w1y = v1 / n1, v2 / n1
            G0 = K00 * d0 + K01 * d1 + K02 * d2 + R0 * w0x
            G1 = K10 * d0 + K11 * d1 + K12 * d2 + R1 * w1x
            G2 = K20 * d0 + K21 * d1 + K22 * d2 + R0 * w0y + R1 * w1y
            h0 = R0 / n0
            h1 = R1 / n1
            H00 = K00 + h0 * w0y * w0y
            H11 = K11 + h1 * w1y * w1y
            H22 = K22 + h0 * w0x * w0x + h1 * w1x * w1x
            H01 = K01 + 0.0 * h0
            H02 = K02 - h0 * w0x * w0y
            H12 = K12 - h1 * w1x * w1y
            # Solve H Δ = −G (symmetric 3×3, cofactors).
            C00 = H11 * H22 - H12 * H12
            C01 = H02 * H12 - H01 * H22
            C02 = H01 * H12 - H02 * H11
            C11 = H00 * H22 - H02 * H02
            C12 = H01 * H02 - H00 * H12
            C22 = H00 * H11 - H01 * H01
            det = H00 * C00 + H01 * C01 + H02 * C02
            D0 = -(C00 * G0 + C01 * G1 + C02 * G2) / det
            D1 = -(C01 * G0 + C11 * G1 + C12 * G2) / det
            D2 = -(C02 * G0 + C12 * G1 + C22 * G2) / det
            D0 = np.where(active, D0, 0.0)
            D1 = np.where(active, D1, 0.0)
            D2 = np.where(active, D2, 0.0)
            # Backtracking line search (Armijo), vectorised.
            f_old = objective(v0, v1, v2)
            slope = G0 * D0 + G1 * D1 + G2 * D2
            t = np.ones_like(v0)
            for _ls in range(30):
                f_new = objective(v0 + t * D0, v1 + t * D1, v2 + t * D2)
                ok = f_new <= f_old + 1e-4 * t * slope + 1e-15 * np.abs(f_old)
                if ok.all():
                    break
                t = np.where(ok, t, 0.5 * t)
            v0 = v0 + t * D0
            v1 = v1 + t * D1
            v2 = v2 + t * D2
            step = np.abs(t * D0) + np.abs(t * D1) + np.abs(t * D2)
            active &= step > 1e-14 * scale
            if not active.any():
                break
        n0 = np.hypot(v0, v2)
        n1 = np.hypot(v1, v2)
        k0 = np.divide(R0, n0, out=np.zeros_like(n0), where=n0 > 0)
        k1 = np.divide(R1, n1, out=np.zeros_like(n1), where=n1 > 0)
        return -k0 * v0, -k1 * v1, -k0 * v2, -k1 * v2

    # ------------------------------------------------------------------ static/kinetic
    def solve(self, a0, a1, c, Rs0, Rs1, Rk0, Rk1):
        """Stick within ``Rs`` (μ_s N dt), slide at ``Rk`` (μ_k N dt). Same returns as solve_fixed."""
        P0x, P1x, P0y, P1y, sl0, sl1 = self.solve_fixed(a0, a1, c, Rs0, Rs1)
        need = (sl0 & (Rk0 < Rs0)) | (sl1 & (Rk1 < Rs1))
        if not need.any():
            return P0x, P1x, P0y, P1y, sl0, sl1
        idx = np.flatnonzero(need)
        ever0 = sl0[idx]
        ever1 = sl1[idx]
        rk0, rk1 = Rk0[idx], Rk1[idx]
        rad0 = np.where(ever0, rk0, Rs0[idx])
        rad1 = np.where(ever1, rk1, Rs1[idx])
        a0s, a1s, cs = a0[idx], a1[idx], c[idx]
        for _ in range(2):
            r0x, r1x, r0y, r1y, s0, s1 = self.solve_fixed(a0s, a1s, cs, rad0, rad1)
            P0x[idx], P1x[idx], P0y[idx], P1y[idx] = r0x, r1x, r0y, r1y
            sl0[idx], sl1[idx] = s0, s1
            new0 = s0 & ~ever0 & (rk0 < rad0)
            new1 = s1 & ~ever1 & (rk1 < rad1)
            more = new0 | new1
            if not more.any():
                break
            ever0 |= s0
            ever1 |= s1
            rad0 = np.where(ever0, rk0, rad0)
            rad1 = np.where(ever1, rk1, rad1)
            sub = np.flatnonzero(more)
            idx, ever0, ever1, rk0, rk1, rad0, rad1 = (idx[sub], ever0[sub], ever1[sub], rk0[sub],
                                                       rk1[sub], rad0[sub], rad1[sub])
            a0s, a1s, cs = a0s[sub], a1s[sub], cs[sub]
        return P0x, P1x, P0y, P1y, sl0, sl1
