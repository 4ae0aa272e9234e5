"""Floor friction: a seeded, smooth texture plus rectangular patches.

``Surface(cfg, seed).mu(x, y) -> (mu_s, mu_k)`` evaluates the local static and kinetic
friction coefficients at world positions (arrays of any shape, vectorised).

Texture: ``f(x, y) ∈ [0, 1]`` is a normalised sum of a few plane waves with random
directions, random phases and wavelengths around ``cfg.length_scale``; the local values are
``mu_s · (1 + variation · f)`` and ``mu_k · (1 + variation · f)``. ``cfg.mu_s`` is the
floor's *lowest* value: the texture only adds grip, so a limiter built on ``cfg.mu_s`` is
never optimistic on the plain floor.

Tyres: no two wheels grip alike. ``grip(n)`` gives each robot's right and left wheel a
seeded multiplier in ``[1, 1 + wheel_grip_spread]`` on every coefficient (floor and
patches). Like the texture it only adds grip, so the nominal limit stays safe, but two
robots, or the two wheels of one, slip differently once the limit is off: that is what
makes spacing errors and sideways drift appear, as in the paper's platoon.

Patches (applied in order, a later one wins where they overlap): inside
``[x_min, x_max] × [y_min, y_max]`` (bounds included) the patch's ``mu_s``, without
texture, and ``mu_k = patch.mu_k`` if it is ``>= 0`` else ``patch.mu_s · cfg.mu_k /
cfg.mu_s`` (the floor's ratio). A patch ``mu_k`` above its ``mu_s`` is capped at ``mu_s``.
"""
from __future__ import annotations

import math

import numpy as np

from protocol.scenario import Surface as SurfaceConfig

N_WAVES = 6


class Surface:
    def __init__(self, cfg: SurfaceConfig, seed: int) -> None:
        self.cfg = cfg
        self._seed = int(seed) % 2**64
        rng = np.random.default_rng([self._seed, 0x5355_5246])  # stream tag "SURF"
        k = 2.0 * math.pi / cfg.length_scale * rng.uniform(0.7, 1.3, N_WAVES)
        direction = rng.uniform(0.0, 2.0 * math.pi, N_WAVES)
        self._kx = k * np.cos(direction)
        self._ky = k * np.sin(direction)
        self._phase = rng.uniform(0.0, 2.0 * math.pi, N_WAVES)
        amp = rng.uniform(0.5, 1.0, N_WAVES)
        # f = 1/2 + 1/2 * sum(amp cos(.)) / sum(amp)  ∈ [0, 1]
        self._amp = 0.5 * amp / amp.sum()
        self._patches = []
        for p in cfg.patches:
            mu_k = p.mu_k if p.mu_k >= 0 else p.mu_s * cfg.mu_k / cfg.mu_s
            self._patches.append((p.x_min, p.x_max, p.y_min, p.y_max, p.mu_s, min(mu_k, p.mu_s)))

    def grip(self, n: int) -> np.ndarray | None:
        """Per-wheel tyre multipliers, (2, N): row 0 right, row 1 left; None when uniform."""
        if self.cfg.wheel_grip_spread <= 0.0:
            return None
        rng = np.random.default_rng([self._seed, 0x5459_5245])  # stream tag "TYRE"
        return 1.0 + self.cfg.wheel_grip_spread * rng.uniform(0.0, 1.0, (2, n))

    def texture(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The smooth texture ``f(x, y) ∈ [0, 1]``."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        arg = x[..., None] * self._kx + y[..., None] * self._ky + self._phase
        return 0.5 + np.cos(arg) @ self._amp

    def mu(self, x: np.ndarray, y: np.ndarray,
           texture: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Local ``(mu_s, mu_k)`` at world positions ``x, y`` (same shape as the inputs).

        ``texture``: precomputed ``texture(x', y')`` to use instead of evaluating it at
        ``(x, y)`` (the world samples the smooth texture once per control period; patches
        are always tested at ``(x, y)``).
        """
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        cfg = self.cfg
        if cfg.variation > 0.0:
            f = self.texture(x, y) if texture is None else texture
            scale = 1.0 + cfg.variation * f
            mu_s = cfg.mu_s * scale
            mu_k = cfg.mu_k * scale
        else:
            mu_s = np.full(np.broadcast_shapes(x.shape, y.shape), cfg.mu_s)
            mu_k = np.full_like(mu_s, cfg.mu_k)
        for x_min, x_max, y_min, y_max, p_mu_s, p_mu_k in self._patches:
            inside = (x >= x_min) & (x <= x_max) & (y >= y_min) & (y <= y_max)
            if inside.any():
                mu_s = np.where(inside, p_mu_s, mu_s)
                mu_k = np.where(inside, p_mu_k, mu_k)
        return mu_s, mu_k
