"""The contact model of the reference paper (d'Ortona et al. 2015, section II).

Normal force
------------
For two spheres ``i`` and ``j`` with overlap ``delta = r_i + r_j - |x_i - x_j|``
and unit normal ``n = (x_i - x_j) / |x_i - x_j|`` (pointing from ``j`` to
``i``), the force on ``i`` is the linear spring-dashpot

    F_n = [k_n delta - c_n (V_ij . n)] n,   c_n = 2 |gamma_n| m_eff,

with ``V_ij`` the relative velocity of the contact points (``i`` minus
``j``), ``m_eff = m_i m_j / (m_i + m_j)`` (``m_eff = m_i`` against a wall, which
has infinite mass) and

    k_n = m_eff [(pi / t_c)**2 + gamma_n**2],   gamma_n = ln(e) / t_c.

The paper writes the damping term as ``-2 gamma_n m_eff (V_ij . n)``; with
``gamma_n = ln(e)/t_c < 0`` that literal sign would *accelerate* an approaching
pair. We use ``|gamma_n|`` so that damping opposes the normal relative
velocity, which is what makes the paper's ``k_n`` and ``gamma_n`` give a
contact of duration exactly ``t_c`` and a restitution coefficient exactly ``e``
for every pair, whatever its sizes and densities.

The normal force is **not** clamped to be non-negative: the law is used as the
paper writes it (linear), so that a contact ends when the overlap returns to
zero, after exactly ``t_c``, with normal restitution exactly ``e``. Near the
end of a damped contact the force is therefore slightly attractive (by at most
``c_n`` times the separation speed); the Coulomb limit uses ``|F_n|``.

Tangential force
----------------
The tangential spring (Cundall & Strack) with Coulomb truncation,

    F_t = -min(|mu F_n|, |k_s zeta|) zeta_hat,

where ``zeta`` is the tangential displacement integrated since the contact
began (``zeta += V_s dt`` each step, ``V_s`` the tangential relative velocity of
the contact points). At every step ``zeta`` is first projected onto the current
tangent plane and rescaled to its former length (so it follows the pair as it
rolls), and while sliding it is truncated to the Coulomb limit,
``zeta = -F_t / k_s``. The paper writes the direction as ``-sgn(V_s)``; the
spring direction used here equals it during gross sliding and gives the
elastic stick regime its restoring force. The paper does not give ``k_s``; the
default is ``k_s = 2/7 k_n`` (per pair), for which the tangential oscillation
of a sphere stuck to a wall has the same period as the normal one, so sticking
contacts end with the contact point's tangential velocity reversed.
There is no tangential damping.

Gross sliding (Chung & Ooi 2011, test 4) follows ``v_t' = v_t - mu (1 + e) v_n``
within 1 % for weakly damped contacts (``e >= 0.8``, the paper's 0.87). For
strongly damped ones (``e <= 0.5``) two features of this linear law show: the
normal force jumps to ``c_n v_n`` at first touch, so the spring needs a
moment to reach the Coulomb limit, and the short attractive end phase still
carries friction. Measured at ``e = 0.5``, ``mu = 0.1``, ``tan(theta) = 2 x``
the sliding limit: the spin is 5.6 % above the Chung & Ooi value. Friction coefficients are separate for
particle-particle (``mu_particle``) and particle-wall (``mu_wall``) contacts.

Torque arm
----------
Forces act at the middle of the overlap: the lever arm of ``i`` is
``r_i - delta/2`` (``r_j - delta/2`` for ``j``), used both for the contact
point velocity and the torque ``-(r_i - delta/2) n x F_t``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tumblerlab.errors import ConfigError

__all__ = ["ContactLaw"]


@dataclass(frozen=True)
class ContactLaw:
    """Parameters of the linear spring-dashpot contact with Coulomb friction.

    Parameters
    ----------
    t_c_s : float
        Collision time ``t_c`` [s], the same for every pair (> 0).
    restitution : float
        Normal restitution coefficient ``e`` in ``(0, 1]``.
    mu_particle : float
        Coulomb friction coefficient between mobile particles (>= 0).
    mu_wall : float
        Coulomb friction coefficient between a particle and a wall, smooth or
        made of fixed particles (>= 0).
    ks_over_kn : float
        Tangential to normal stiffness ratio ``k_s / k_n`` (> 0); default 2/7.

    Examples
    --------
    >>> law = ContactLaw(t_c_s=1e-4, restitution=0.87, mu_particle=0.7, mu_wall=0.7)
    >>> round(law.gamma_n, 3)
    -1392.621
    """

    t_c_s: float = 1e-4
    restitution: float = 0.87
    mu_particle: float = 0.7
    mu_wall: float = 0.7
    ks_over_kn: float = 2.0 / 7.0

    def __post_init__(self):
        checks = [
            ("t_c_s", self.t_c_s, lambda v: v > 0, "a collision time in seconds greater than zero"),
            ("restitution", self.restitution, lambda v: 0 < v <= 1,
             "a restitution coefficient in (0, 1]"),
            ("mu_particle", self.mu_particle, lambda v: v >= 0, "a friction coefficient >= 0"),
            ("mu_wall", self.mu_wall, lambda v: v >= 0, "a friction coefficient >= 0"),
            ("ks_over_kn", self.ks_over_kn, lambda v: v > 0, "a stiffness ratio greater than zero"),
        ]
        for name, value, ok, expected in checks:
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ConfigError(f"ContactLaw.{name}: expected {expected}; got {value!r}") from None
            if not math.isfinite(v) or not ok(v):
                raise ConfigError(f"ContactLaw.{name}: expected {expected}; got {value!r}")
            object.__setattr__(self, name, v)

    @property
    def gamma_n(self) -> float:
        """``ln(e) / t_c`` [1/s]; negative for ``e < 1``, zero for ``e = 1``."""
        return math.log(self.restitution) / self.t_c_s

    @property
    def frictionless(self) -> bool:
        """True when both friction coefficients are zero (no rotation, no history)."""
        return self.mu_particle == 0.0 and self.mu_wall == 0.0

    @property
    def stiffness_per_mass(self) -> float:
        """``k_n / m_eff = (pi/t_c)**2 + gamma_n**2`` [1/s**2]."""
        return (math.pi / self.t_c_s) ** 2 + self.gamma_n ** 2

    @property
    def damping_per_mass(self) -> float:
        """``c_n / m_eff = 2 |gamma_n|`` [1/s]; the damping force is ``-c_n (V . n)``."""
        return 2.0 * abs(self.gamma_n)

    def normal_stiffness(self, m_eff_kg):
        """Normal stiffness ``k_n = m_eff [(pi/t_c)**2 + gamma_n**2]`` [N/m].

        Parameters
        ----------
        m_eff_kg : float or ndarray
            Effective mass of the pair [kg] (the particle's mass against a wall).
        """
        return m_eff_kg * self.stiffness_per_mass

    def tangential_stiffness(self, m_eff_kg):
        """Tangential stiffness ``k_s = (k_s/k_n) k_n`` [N/m]."""
        return self.ks_over_kn * self.normal_stiffness(m_eff_kg)

    def normal_damping(self, m_eff_kg):
        """Normal damping coefficient ``c_n = 2 |gamma_n| m_eff`` [kg/s]."""
        return m_eff_kg * self.damping_per_mass

    @staticmethod
    def effective_mass(m_i_kg, m_j_kg=math.inf):
        """Reduced mass ``m_i m_j / (m_i + m_j)`` [kg]; ``m_i`` where ``m_j`` is infinite (a wall).

        Parameters
        ----------
        m_i_kg, m_j_kg : float or ndarray
            Masses [kg]; arrays broadcast.
        """
        m_i = np.asarray(m_i_kg, dtype=float)
        m_j = np.asarray(m_j_kg, dtype=float)
        with np.errstate(invalid="ignore"):
            out = np.where(np.isinf(m_j), m_i, m_i * m_j / (m_i + m_j))
        return float(out) if out.ndim == 0 else out



def oblique_wall_rebound(law, v_normal_m_s, v_tangential_m_s, radius_m):
    """Closed-form rebound of a non-spinning sphere hitting a flat wall obliquely.

    Parameters
    ----------
    law : ContactLaw
        Uses ``restitution``, ``mu_wall``, ``ks_over_kn`` and ``t_c_s``.
    v_normal_m_s : float
        Approach speed along the wall normal [m/s] (> 0).
    v_tangential_m_s : float
        Tangential speed [m/s] (>= 0).
    radius_m : float
        Sphere radius [m].

    Returns
    -------
    v_t_after_m_s : float
        Tangential velocity of the centre after the impact [m/s].
    spin_after_rad_s : float
        Spin after the impact [rad/s], about ``n x t`` (``n`` the wall normal,
        ``t`` the direction of the tangential velocity): the rolling sense.
    regime : str
        ``"sliding"`` when ``tan(theta) >= 3.5 mu (1 + e)`` (Chung & Ooi 2011,
        test 4): the contact slides throughout, ``v_t' = v_t - mu (1 + e) v_n``
        and ``spin' = 5 mu (1 + e) v_n / (2 R)``.
        ``"sticking"`` when ``sqrt(k_s / (3.5 k_n)) tan(theta) < 0.8 mu``: the
        spring force stays well below the Coulomb limit (for an undamped
        contact their ratio is constant and equal to ``sqrt(k_s/(3.5 k_n))
        tan(theta)``); the contact point then oscillates on the tangential
        spring with ``omega_t**2 = 3.5 k_s / m`` and leaves with its tangential
        velocity multiplied by ``cos(omega_t t_c)``.
        ``"partial"`` otherwise (no closed form; NaNs are returned).
    """
    e, mu = law.restitution, law.mu_wall
    tan_theta = v_tangential_m_s / v_normal_m_s
    if tan_theta >= 3.5 * mu * (1 + e):
        dv = mu * (1 + e) * v_normal_m_s
        return v_tangential_m_s - dv, 2.5 * dv / radius_m, "sliding"
    if math.sqrt(law.ks_over_kn / 3.5) * tan_theta < 0.8 * mu:
        omega_t = math.sqrt(3.5 * law.ks_over_kn * law.stiffness_per_mass)
        u_after = v_tangential_m_s * math.cos(omega_t * law.t_c_s)
        impulse_per_mass = (v_tangential_m_s - u_after) / 3.5
        return v_tangential_m_s - impulse_per_mass, 2.5 * impulse_per_mass / radius_m, "sticking"
    return math.nan, math.nan, "partial"
