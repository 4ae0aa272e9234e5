"""True planar dynamics of N differential-drive robots with slipping wheels (vectorised).

State per robot (world frame unless noted): CoM position ``(x, y)``, heading ``phi``, CoM
velocity ``(vx, vy)``, yaw rate ``omega``, wheel angles and spin rates (index 0 = right
wheel at y = −b, 1 = left wheel at y = +b in the body frame). Poses exposed to the rest
of the code are of the axle midpoint, ``d`` behind the CoM.

One physics substep ``dt``:

1. motor model turns the commanded torque into the applied torque;
2. the torque impulse ``τ dt`` goes into the wheel spins;
3. the contact impulses are solved exactly at the velocity level (world/contact.py) with
   the local friction of the floor under each wheel and the wheel normal loads;
4. velocities are updated with the impulses, positions integrated with the new velocities
   (semi-implicit Euler).

No loop over robots: every operation is on arrays of length N.
"""
from __future__ import annotations

import numpy as np

from protocol.params import RobotParams
from protocol.scenario import Scenario
from world.contact import ContactSolver
from world.motor import Motor
from world.surface import Surface


class WorldCore:
    """Physics of every robot of a run. See the module docstring and docs/model.md."""

    def __init__(self, params: RobotParams, scenario: Scenario, start_poses: np.ndarray) -> None:
        poses = np.array(start_poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] < 1:
            raise ValueError(f"start_poses must have shape (N, 3), got {poses.shape}")
        if not np.isfinite(poses).all():
            raise ValueError("start_poses must be finite")
        self.params = params
        self.scenario = scenario
        self.n = n = poses.shape[0]
        self.dt = float(scenario.sim.physics_substep)
        self.substeps = int(scenario.sim.substeps)
        self.load_transfer = bool(scenario.world.load_transfer)
        self.surface = Surface(scenario.surface, scenario.sim.seed)
        self._grip = self.surface.grip(n)
        self.motor = Motor(params, scenario.motor)
        self.solver = ContactSolver(params)

        p = params
        self._m = p.m_t
        self._Iz = p.I_z
        self._Iw = p.I_wy
        self._b, self._d, self._r = p.b, p.d, p.r
        self._N0 = p.normal_load
        self._dN_per_accel = p.m_t * p.h / (2.0 * (p.d + p.e))

        phi = poses[:, 2].copy()
        self.phi = phi
        self.x = poses[:, 0] + p.d * np.cos(phi)  # CoM
        self.y = poses[:, 1] + p.d * np.sin(phi)
        self.vx = np.zeros(n)
        self.vy = np.zeros(n)
        self._u_x = np.zeros(n)
        self._u_y = np.zeros(n)
        self.omega = np.zeros(n)
        self._theta = np.zeros((2, n))
        self._thdot = np.zeros((2, n))
        self._ax_prev = np.zeros(n)  # body forward acceleration of the previous substep
        self._uniform = None

        self._substep_count = 0
        self.step_index = 0
        self.nonfinite_inputs = 0  # torque entries that were NaN/inf and replaced by 0
        self._zero_stats()
        self.wheels = self._stats_dict(1)
        self._last = None  # raw contact data of the last substep (see `contact`)

    # ------------------------------------------------------------------ time
    @property
    def t(self) -> float:
        return self._substep_count * self.dt

    # ------------------------------------------------------------------ state accessors
    def axle_pose(self) -> np.ndarray:
        c, s = np.cos(self.phi), np.sin(self.phi)
        return np.column_stack((self.x - self._d * c, self.y - self._d * s, self.phi))

    def com_pose(self) -> np.ndarray:
        return np.column_stack((self.x, self.y, self.phi))

    # Body-frame velocities are reported as the contact solver left them (in the frame of
    # the heading at the last impulse): then a rolling wheel has exactly zero slip in the
    # reported state. The world-frame velocity (vx, vy) is the integrated state; between
    # the two there is only the rotation ω·dt of one substep.
    def body_velocity(self) -> np.ndarray:
        """CoM velocity in the body frame, (N, 2): forward, lateral."""
        return np.column_stack((self._u_x, self._u_y))

    def forward_speed(self) -> np.ndarray:
        """Velocity of the axle midpoint along the heading (equals the CoM's)."""
        return self._u_x.copy()

    def lateral_speed(self) -> np.ndarray:
        """Sideways velocity of the axle midpoint (the wheels' common lateral slip)."""
        return self._u_y - self._d * self.omega

    @property
    def wheel_angle(self) -> np.ndarray:
        return self._theta.T.copy()

    @property
    def wheel_rate(self) -> np.ndarray:
        return self._thdot.T.copy()

    def momentum_like(self) -> np.ndarray:
        """m_t v_forward + I_wy (θ̇_R + θ̇_L) / r; d/dt of it is (τ_R + τ_L)/r on a straight line."""
        return self._m * self.forward_speed() + self._Iw * (self._thdot[0] + self._thdot[1]) / self._r

    def kinetic_energy(self) -> np.ndarray:
        return (0.5 * self._m * (self.vx**2 + self.vy**2) + 0.5 * self._Iz * self.omega**2
                + 0.5 * self._Iw * (self._thdot[0]**2 + self._thdot[1]**2))

    def set_velocity(self, forward: np.ndarray | float = 0.0, lateral: np.ndarray | float = 0.0,
                     omega: np.ndarray | float = 0.0, wheel_rate: np.ndarray | None = None) -> None:
        """Set the CoM velocity (body frame), yaw rate and wheel rates (N, 2); for tests and
        initial conditions. ``wheel_rate`` None = rolling: each wheel at its contact speed."""
        n = self.n
        u_x = np.broadcast_to(np.asarray(forward, dtype=float), (n,))
        u_y = np.broadcast_to(np.asarray(lateral, dtype=float), (n,))
        w = np.broadcast_to(np.asarray(omega, dtype=float), (n,)).copy()
        c, s = np.cos(self.phi), np.sin(self.phi)
        self.vx = c * u_x - s * u_y
        self.vy = s * u_x + c * u_y
        self._u_x = u_x.copy()
        self._u_y = u_y.copy()
        self.omega = w
        if wheel_rate is None:
            self._thdot = np.vstack(((u_x + self._b * w) / self._r, (u_x - self._b * w) / self._r))
        else:
            self._thdot = np.array(np.broadcast_to(np.asarray(wheel_rate, dtype=float), (n, 2)).T)
        self._ax_prev = np.zeros(n)

    @property
    def contact(self) -> dict[str, np.ndarray]:
        """Contact data of the last substep alone, (2, N) arrays (row 0 right, 1 left; body
        frame): force_long, force_lat [N], normal [N], mu_s, mu_k, slip_long, slip_lat,
        slip_speed [m/s] (after the impulse), sliding (bool), torque (applied) [N m]."""
        if self._last is None:
            return {}
        P0x, P1x, P0y, P1y, normal, mu_s, mu_k, s0, s1, lat, sl0, sl1, tau = self._last
        inv_dt = 1.0 / self.dt
        slip_long = np.vstack((s0, s1))
        slip_lat = np.vstack((lat, lat))
        return {
            "force_long": np.vstack((P0x, P1x)) * inv_dt,
            "force_lat": np.vstack((P0y, P1y)) * inv_dt,
            "normal": np.broadcast_to(normal, (2, self.n)).copy(),
            "mu_s": mu_s.copy(),
            "mu_k": mu_k.copy(),
            "slip_long": slip_long,
            "slip_lat": slip_lat,
            "slip_speed": np.hypot(slip_long, slip_lat),
            "sliding": np.vstack((sl0, sl1)),
            "torque": tau.copy(),
        }

    # ------------------------------------------------------------------ stepping
    def _check_torque(self, tau_cmd: np.ndarray, active: np.ndarray | None) -> np.ndarray:
        tau = np.array(tau_cmd, dtype=float)
        if tau.shape != (self.n, 2):
            raise ValueError(f"tau_cmd must have shape ({self.n}, 2), got {tau.shape}")
        bad = ~np.isfinite(tau)
        if bad.any():
            self.nonfinite_inputs += int(bad.sum())
            tau[bad] = 0.0
        if active is not None:
            act = np.asarray(active, dtype=bool)
            if act.shape != (self.n,):
                raise ValueError(f"active must have shape ({self.n},), got {act.shape}")
            tau[~act] = 0.0
        return np.ascontiguousarray(tau.T)  # (2, N)

    def step(self, tau_cmd: np.ndarray, active: np.ndarray | None = None) -> None:
        """Advance one control period (``sim.substeps`` substeps) with torques held constant."""
        tau = self._check_torque(tau_cmd, active)
        self._zero_stats()
        texture = self._texture_now()
        friction = None
        if not self.surface.cfg.patches:
            # no patches: the friction under each wheel is fixed for the control period
            friction = self.surface.mu(*self._wheel_positions(), texture) if texture is not None else \
                self._uniform_friction()
            if self._grip is not None:
                friction = (friction[0] * self._grip, friction[1] * self._grip)
        for _ in range(self.substeps):
            self._substep(tau, texture, friction)
        self.wheels = self._stats_dict(self.substeps)
        self.step_index += 1

    def substep(self, tau_cmd: np.ndarray, active: np.ndarray | None = None) -> None:
        """One physics substep (tests); ``wheels`` then describes this substep alone."""
        tau = self._check_torque(tau_cmd, active)
        self._zero_stats()
        self._substep(tau)
        self.wheels = self._stats_dict(1)

    def _zero_stats(self) -> None:
        n = self.n
        self._acc_torque = np.zeros((2, n))
        self._acc_flong = np.zeros((2, n))
        self._acc_flat = np.zeros((2, n))
        self._acc_normal = np.zeros((2, n))
        self._max_slip = np.zeros((2, n))
        self._any_slide = np.zeros((2, n), dtype=bool)
        self._last_mu = np.zeros((2, n))

    def _stats_dict(self, k: int) -> dict[str, np.ndarray]:
        inv = 1.0 / k
        return {
            "torque": (self._acc_torque * inv).T.copy(),
            "force_long": (self._acc_flong * inv).T.copy(),
            "force_lat": (self._acc_flat * inv).T.copy(),
            "normal": (self._acc_normal * inv).T.copy(),
            "slip_speed": self._max_slip.T.copy(),
            "slipping": self._any_slide.T.copy(),
            "mu": self._last_mu.T.copy(),
        }

    def _wheel_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions of the wheel contacts, (2, N) each: right (body y = −b), left."""
        c, s = np.cos(self.phi), np.sin(self.phi)
        d, b = self._d, self._b
        cx = self.x - d * c
        cy = self.y - d * s
        return np.vstack((cx + b * s, cx - b * s)), np.vstack((cy - b * c, cy + b * c))

    def _texture_now(self) -> np.ndarray | None:
        """Floor texture under the wheels now (None on a uniform floor)."""
        if self.surface.cfg.variation <= 0.0:
            return None
        return self.surface.texture(*self._wheel_positions())

    def _uniform_friction(self) -> tuple[np.ndarray, np.ndarray]:
        if self._uniform is None or self._uniform[0].shape[1] != self.n:
            cfg = self.surface.cfg
            self._uniform = (np.full((2, self.n), cfg.mu_s), np.full((2, self.n), cfg.mu_k))
        return self._uniform

    def _substep(self, tau_cmd: np.ndarray, texture: np.ndarray | None = None,
                 friction: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        dt = self.dt
        m, Iz, Iw, b, d, r = self._m, self._Iz, self._Iw, self._b, self._d, self._r
        thdot = self._thdot

        # 1-2. motor and torque impulse on the wheel spins
        tau = self.motor.apply(tau_cmd, thdot)
        thdot += tau * (dt / Iw)

        # body-frame velocities
        c, s = np.cos(self.phi), np.sin(self.phi)
        vx, vy, w = self.vx, self.vy, self.omega
        u_x = c * vx + s * vy
        u_y = c * vy - s * vx

        # contact positions (world) and local friction; the smooth texture is sampled at the
        # start of the control period (step), patches at every substep
        if friction is None:
            bx = b * s
            by = b * c
            cx = self.x - d * c
            cy = self.y - d * s
            wx = np.vstack((cx + bx, cx - bx))  # right wheel at body y = -b, left at +b
            wy = np.vstack((cy - by, cy + by))
            mu_s, mu_k = self.surface.mu(wx, wy, texture)
            if self._grip is not None:
                mu_s, mu_k = mu_s * self._grip, mu_k * self._grip
        else:
            mu_s, mu_k = friction

        # normal loads (the same on both drive wheels)
        if self.load_transfer:
            n1 = np.maximum(self._N0 + self._dN_per_accel * self._ax_prev, 0.0)
            normal = np.vstack((n1, n1))
            Rs = mu_s * (normal * dt)
            Rk = mu_k * (normal * dt)
        else:
            normal = self._N0
            Rs = mu_s * (normal * dt)
            Rk = mu_k * (normal * dt) if mu_k is not mu_s else Rs

        # pre-impulse slips and the exact contact solve
        bw = b * w
        a0 = u_x + bw - r * thdot[0]
        a1 = u_x - bw - r * thdot[1]
        lat = u_y - d * w
        P0x, P1x, P0y, P1y, sl0, sl1 = self.solver.solve(a0, a1, lat, Rs[0], Rs[1], Rk[0], Rk[1])

        # apply impulses
        Px = P0x + P1x
        Q = P0y + P1y
        u_x = u_x + Px / m
        u_y = u_y + Q / m
        w = w + (b * (P0x - P1x) - d * Q) / Iz
        thdot[0] -= (r / Iw) * P0x
        thdot[1] -= (r / Iw) * P1x
        self._ax_prev = Px / (m * dt)

        # post-impulse slip (from the updated state)
        bw = b * w
        lat = u_y - d * w
        s0 = np.hypot(u_x + bw - r * thdot[0], lat)
        s1 = np.hypot(u_x - bw - r * thdot[1], lat)

        # back to world frame and integrate positions with the new velocities
        self.vx = vx = c * u_x - s * u_y
        self.vy = vy = s * u_x + c * u_y
        self._u_x = u_x
        self._u_y = u_y
        self.omega = w
        self.x += vx * dt
        self.y += vy * dt
        self.phi += w * dt
        self._theta += thdot * dt
        self._substep_count += 1

        # statistics
        inv_dt = 1.0 / dt
        self._acc_torque += tau
        self._acc_flong[0] += P0x * inv_dt
        self._acc_flong[1] += P1x * inv_dt
        self._acc_flat[0] += P0y * inv_dt
        self._acc_flat[1] += P1y * inv_dt
        self._acc_normal += normal
        np.maximum(self._max_slip[0], s0, out=self._max_slip[0])
        np.maximum(self._max_slip[1], s1, out=self._max_slip[1])
        self._any_slide[0] |= sl0
        self._any_slide[1] |= sl1
        self._last_mu = mu_s
        self._last = (P0x, P1x, P0y, P1y, normal, mu_s, mu_k, u_x + bw - r * thdot[0],
                      u_x - bw - r * thdot[1], lat, sl0, sl1, tau)
