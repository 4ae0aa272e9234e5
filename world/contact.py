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
* DD, both slide: each slip is ``−μ_i P_i`` (``μ_i > 0``), which makes the impulses linear
  in the two multipliers; the two conditions ``|P_i| = R_i`` are solved by Newton
  (``_solve_dd``), the impulses end exactly on the disks, opposite the slips.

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
NEWTON_MAX_ITER = 30
NEWTON_TOL = 1e-10  # relative residual of |P_i| = R_i at which a DD solve is converged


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
        self._Asym = tuple(float(self.A[i, j]) for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)))
        self.fallbacks = 0  # DD solves that needed the continuation fallback

    # ------------------------------------------------------------------ fixed radii
    def solve_fixed(self, a0, a1, c, R0, R1):
        """Coulomb impulses for fixed disk radii. Returns (P0x, P1x, P0y, P1y, slide0, slide1)."""
        (K00, K01, K02), (K10, K11, K12), (K20, K21, K22) = self._Kf
        p0 = -(K00 * a0 + K01 * a1 + K02 * c)
        p1 = -(K10 * a0 + K11 * a1 + K12 * c)
        q = -(K20 * a0 + K21 * a1 + K22 * c)
        R0t = R0 * (1.0 + STICK_TOL)
        R1t = R1 * (1.0 + STICK_TOL)
        cap0 = np.sqrt(np.maximum(R0t * R0t - p0 * p0, 0.0))
        cap1 = np.sqrt(np.maximum(R1t * R1t - p1 * p1, 0.0))
        capsum = cap0 + cap1
        ss = (np.abs(p0) <= R0t) & (np.abs(p1) <= R1t) & (np.abs(q) <= capsum)

        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(capsum > 0, cap0 / capsum, 0.5)
        P0y = q * frac
        P1y = q - P0y
        if ss.all():
            f = np.zeros(a0.shape, dtype=bool)
            return p0, p1, P0y, P1y, f, f.copy()
        P0x = p0.copy()
        P1x = p1.copy()
        slide0 = np.zeros(a0.shape, dtype=bool)
        slide1 = np.zeros(a0.shape, dtype=bool)
        idx = np.flatnonzero(~ss)
        r = self._solve_not_ss(a0[idx], a1[idx], c[idx], R0[idx], R1[idx], p0[idx], p1[idx], q[idx],
                               R0t[idx], R1t[idx])
        P0x[idx], P1x[idx], P0y[idx], P1y[idx], slide0[idx], slide1[idx] = r
        return P0x, P1x, P0y, P1y, slide0, slide1

    def _solve_not_ss(self, a0, a1, c, R0, R1, p0, p1, q, R0t, R1t):
        """The robots whose wheels cannot both stick: SD_0, SD_1 or DD."""
        ap0 = np.abs(p0)
        ap1 = np.abs(p1)
        e0, e1 = self.e
        # SD_0: wheel 0 slides at radius R0, wheel 1 sticks.
        dp0 = np.copysign(R0, p0) - p0
        sd0_p1 = p1 + dp0 * e0[1]
        sd0_q = q + dp0 * e0[2]
        sd0 = (ap0 > R0t) & (sd0_p1 * sd0_p1 + sd0_q * sd0_q <= R1t * R1t)
        # SD_1: wheel 1 slides at radius R1, wheel 0 sticks.
        dp1 = np.copysign(R1, p1) - p1
        sd1_p0 = p0 + dp1 * e1[0]
        sd1_q = q + dp1 * e1[2]
        sd1 = (ap1 > R1t) & (sd1_p0 * sd1_p0 + sd1_q * sd1_q <= R0t * R0t)
        both = sd0 & sd1
        if both.any():  # impossible in exact arithmetic (the solution is unique): tie-break
            take0 = ap0 * R1 >= ap1 * R0
            sd0 &= ~both | take0
            sd1 &= ~both | ~take0
        dd = ~(sd0 | sd1)
        P0x = np.where(sd0, p0 + dp0, sd1_p0)
        P1x = np.where(sd0, sd0_p1, p1 + dp1)
        P0y = np.where(sd0, 0.0, sd1_q)
        P1y = np.where(sd0, sd0_q, 0.0)
        if dd.any():
            idx = np.flatnonzero(dd)
            P0x[idx], P1x[idx], P0y[idx], P1y[idx] = self._solve_dd(
                a0[idx], a1[idx], c[idx], R0[idx], R1[idx], p0[idx], p1[idx], q[idx])
        return P0x, P1x, P0y, P1y, sd0 | dd, sd1 | dd

    def _solve_dd(self, a0, a1, c, R0, R1, p0, p1, q):
        """Both wheels sliding.

        At the solution the slip of wheel i is ``−μ_i P_i`` with ``μ_i = |slip_i| / R_i > 0``
        (slip opposite the impulse). For given μ the impulses are linear:
        ``P = −(A + Λ)⁻¹ s₀`` with ``Λ = diag(μ_R, μ_L, μ_R μ_L / (μ_R + μ_L))`` (the shared
        lateral slip sees the two wheels in parallel) and the lateral impulse split
        ``f : 1 − f`` with ``f = μ_L / (μ_R + μ_L)``. In the variables ``σ = μ_R + μ_L`` and
        ``f`` (``Λ = σ diag(1 − f, f, f (1 − f))``) the two conditions ``1/|P_i| = 1/R_i``
        (a two-disk trust-region "secular equation") are smooth and Newton converges in a
        few iterations. A root with ``σ > 0``, ``0 < f < 1`` is a KKT point of the convex
        problem, hence the unique Coulomb solution. Solves that do not converge to one are
        redone by a (slower, globally convergent) smoothing continuation.
        """
        n = a0.size
        P0x = np.empty(n)
        P1x = np.empty(n)
        P0y = np.empty(n)
        P1y = np.empty(n)
        done = np.zeros(n, dtype=bool)
        (A00, A01, A02), (A10, A11, A12), (A20, A21, A22) = self._Af
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # Initial μ: the slips left by the stick impulses (lateral split evenly) scaled
            # onto their disks.
            hq = 0.5 * q
            s0 = np.minimum(1.0, R0 / np.sqrt(p0 * p0 + hq * hq))
            s1 = np.minimum(1.0, R1 / np.sqrt(p1 * p1 + hq * hq))
            G0, G1, GQ = p0 * s0, p1 * s1, hq * (s0 + s1)
            v0 = a0 + A00 * G0 + A01 * G1 + A02 * GQ
            v1 = a1 + A10 * G0 + A11 * G1 + A12 * GQ
            v2 = c + A20 * G0 + A21 * G1 + A22 * GQ
            v2 *= v2
            floor = 1e-3 * A00
            m0 = np.maximum(np.sqrt(v0 * v0 + v2) / R0, floor)
            m1 = np.maximum(np.sqrt(v1 * v1 + v2) / R1, floor)
            m0[~np.isfinite(m0)] = floor
            m1[~np.isfinite(m1)] = floor
            sg = m0 + m1
            f = m1 / sg
            idx = None  # rows still iterating (None: all)
            sa0, sa1, sc, sR0, sR1 = a0, a1, c, R0, R1
            for _ in range(NEWTON_MAX_ITER):
                X0, Y0, X1, Y1, g0, g1, J0f, J0s, J1f, J1s = self._dd_system(sa0, sa1, sc, sR0, sR1, f, sg)
                conv = np.maximum(np.abs(g0) * sR0, np.abs(g1) * sR1) <= NEWTON_TOL
                nconv = np.count_nonzero(conv)
                if nconv:
                    ci = np.flatnonzero(conv) if idx is None else idx[conv]
                    P0x[ci], P0y[ci], P1x[ci], P1y[ci] = X0[conv], Y0[conv], X1[conv], Y1[conv]
                    fc, sc_ = f[conv], sg[conv]
                    done[ci] = (sc_ > 0.0) & (fc > 0.0) & (fc < 1.0)
                    if nconv == conv.size:
                        break
                det = J0f * J1s - J0s * J1f
                df = (J0s * g1 - J1s * g0) / det
                ds = (J1f * g0 - J0f * g1) / det
                # keep f inside (0, 1): at most half way to the bound; σ is left free (the
                # system is smooth through 0; the root accepted must have σ > 0)
                fn = f + df
                t = np.where(fn > 1.0, 0.5 * (1.0 - f) / df, np.where(fn < 0.0, -0.5 * f / df, 1.0))
                f = f + t * df
                sg = sg + t * ds
                if nconv:
                    keep = ~conv
                    idx = np.flatnonzero(keep) if idx is None else idx[keep]
                    sa0, sa1, sc, sR0, sR1 = sa0[keep], sa1[keep], sc[keep], sR0[keep], sR1[keep]
                    f, sg = f[keep], sg[keep]
            # Exactly on the disks (the root is found to NEWTON_TOL relative).
            k0 = R0 / np.sqrt(P0x * P0x + P0y * P0y)
            k1 = R1 / np.sqrt(P1x * P1x + P1y * P1y)
            P0x *= k0
            P0y *= k0
            P1x *= k1
            P1y *= k1
        if not done.all():
            bad = np.flatnonzero(~done)
            P0x[bad], P1x[bad], P0y[bad], P1y[bad] = self._continuation(
                a0[bad], a1[bad], c[bad], R0[bad], R1[bad])
            self.fallbacks += bad.size
        return P0x, P1x, P0y, P1y

    def _dd_system(self, a0, a1, c, R0, R1, f, sg):
        """Impulses for (f, σ), residuals 1/|P_i| − 1/R_i and their Jacobian."""
        A00, A11, A22, A01, A02, A12 = self._Asym
        h = 1.0 - f
        sh = sg * h
        sf = sg * f
        fh = f * h
        B00 = A00 + sh
        B11 = A11 + sf
        B22 = A22 + sf * h
        # inverse of the symmetric B = A + Λ by cofactors
        C00 = B11 * B22 - A12 * A12
        C01 = A02 * A12 - A01 * B22
        C02 = A01 * A12 - A02 * B11
        C11 = B00 * B22 - A02 * A02
        C12 = A01 * A02 - B00 * A12
        C22 = B00 * B11 - A01 * A01
        ninv = -1.0 / (B00 * C00 + A01 * C01 + A02 * C02)
        # P = −B⁻¹ s₀
        X0 = (C00 * a0 + C01 * a1 + C02 * c) * ninv
        X1 = (C01 * a0 + C11 * a1 + C12 * c) * ninv
        Q = (C02 * a0 + C12 * a1 + C22 * c) * ninv
        # dP/dσ = −B⁻¹ diag(h, f, f h) P ; dP/df = −B⁻¹ σ diag(−1, 1, 1 − 2f) P
        e0, e1, e2 = h * X0, f * X1, fh * Q
        dX0_s = (C00 * e0 + C01 * e1 + C02 * e2) * ninv
        dX1_s = (C01 * e0 + C11 * e1 + C12 * e2) * ninv
        dQ_s = (C02 * e0 + C12 * e1 + C22 * e2) * ninv
        e0, e1, e2 = -sg * X0, sg * X1, (sh - sf) * Q
        dX0_f = (C00 * e0 + C01 * e1 + C02 * e2) * ninv
        dX1_f = (C01 * e0 + C11 * e1 + C12 * e2) * ninv
        dQ_f = (C02 * e0 + C12 * e1 + C22 * e2) * ninv
        Y0 = Q * f
        Y1 = Q * h
        iN0 = 1.0 / np.sqrt(X0 * X0 + Y0 * Y0)
        iN1 = 1.0 / np.sqrt(X1 * X1 + Y1 * Y1)
        g0 = iN0 - 1.0 / R0
        g1 = iN1 - 1.0 / R1
        k0 = -iN0 * iN0 * iN0
        k1 = -iN1 * iN1 * iN1
        J0f = k0 * (X0 * dX0_f + Y0 * (dQ_f * f + Q))
        J0s = k0 * (X0 * dX0_s + Y0 * dQ_s * f)
        J1f = k1 * (X1 * dX1_f + Y1 * (dQ_f * h - Q))
        J1s = k1 * (X1 * dX1_s + Y1 * dQ_s * h)
        return X0, Y0, X1, Y1, g0, g1, J0f, J0s, J1f, J1s

    def _continuation(self, a0, a1, c, R0, R1):
        """Fallback for DD: Newton on the smoothed velocity problem, smoothing shrinking."""
        (K00, K01, K02), (K10, K11, K12), (K20, K21, K22) = self._Kf
        v0, v1, v2 = a0.copy(), a1.copy(), c.copy()  # start from the pre-impulse slips
        scale = np.abs(a0) + np.abs(a1) + np.abs(c) + 1e-300

        def objective(v0, v1, v2, eps2):
            d0, d1, d2 = v0 - a0, v1 - a1, v2 - c
            quad = (K00 * d0 * d0 + K11 * d1 * d1 + K22 * d2 * d2
                    + 2.0 * (K01 * d0 * d1 + K02 * d0 * d2 + K12 * d1 * d2))
            return 0.5 * quad + R0 * np.sqrt(v0 * v0 + v2 * v2 + eps2) + R1 * np.sqrt(v1 * v1 + v2 * v2 + eps2)

        eps = scale
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            v0, v1, v2 = self._smoothed_newton(objective, a0, a1, c, R0, R1, v0, v1, v2, eps, scale)
        n0 = np.hypot(v0, v2)
        n1 = np.hypot(v1, v2)
        k0 = np.divide(R0, n0, out=np.zeros_like(n0), where=n0 > 0)
        k1 = np.divide(R1, n1, out=np.zeros_like(n1), where=n1 > 0)
        return -k0 * v0, -k1 * v1, -k0 * v2, -k1 * v2

    def _smoothed_newton(self, objective, a0, a1, c, R0, R1, v0, v1, v2, eps, scale):
        (K00, K01, K02), (K10, K11, K12), (K20, K21, K22) = self._Kf
        while True:
            eps2 = eps * eps
            for _ in range(8):
                d0, d1, d2 = v0 - a0, v1 - a1, v2 - c
                n0 = np.sqrt(v0 * v0 + v2 * v2 + eps2)
                n1 = np.sqrt(v1 * v1 + v2 * v2 + eps2)
                G0 = K00 * d0 + K01 * d1 + K02 * d2 + R0 * v0 / n0
                G1 = K10 * d0 + K11 * d1 + K12 * d2 + R1 * v1 / n1
                G2 = K20 * d0 + K21 * d1 + K22 * d2 + R0 * v2 / n0 + R1 * v2 / n1
                h0, h1 = R0 / n0**3, R1 / n1**3
                H00 = K00 + h0 * (v2 * v2 + eps2)
                H11 = K11 + h1 * (v2 * v2 + eps2)
                H22 = K22 + h0 * (v0 * v0 + eps2) + h1 * (v1 * v1 + eps2)
                H01 = K01
                H02 = K02 - h0 * v0 * v2
                H12 = K12 - h1 * v1 * v2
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
                f_old = objective(v0, v1, v2, eps2)
                slope = G0 * D0 + G1 * D1 + G2 * D2
                t = np.ones_like(v0)
                for _ls in range(30):
                    good = objective(v0 + t * D0, v1 + t * D1, v2 + t * D2, eps2) <= f_old + 1e-4 * t * slope
                    if good.all():
                        break
                    t = np.where(good, t, 0.5 * t)
                v0, v1, v2 = v0 + t * D0, v1 + t * D1, v2 + t * D2
            if np.all(eps <= 1e-15 * scale):
                return v0, v1, v2
            eps = np.maximum(eps * 0.1, 1e-15 * scale)

    # ------------------------------------------------------------------ static/kinetic
    def solve(self, a0, a1, c, Rs0, Rs1, Rk0, Rk1):
        """Stick within ``Rs`` (μ_s N dt), slide at ``Rk`` (μ_k N dt). Same returns as solve_fixed."""
        P0x, P1x, P0y, P1y, sl0, sl1 = self.solve_fixed(a0, a1, c, Rs0, Rs1)
        need = (sl0 & (Rk0 < Rs0)) | (sl1 & (Rk1 < Rs1))
        if need.any():
            self._kinetic_passes(a0, a1, c, Rs0, Rs1, Rk0, Rk1, need, P0x, P1x, P0y, P1y, sl0, sl1)
        return P0x, P1x, P0y, P1y, sl0, sl1

    def _kinetic_passes(self, a0, a1, c, Rs0, Rs1, Rk0, Rk1, need, P0x, P1x, P0y, P1y, sl0, sl1):
        """Re-solve, in place, the robots with a wheel found sliding, at kinetic radius."""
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
