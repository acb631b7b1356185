"""ContactLaw: the paper's formulas and input validation."""

import math

import pytest

from sim.contact import ContactLaw, oblique_wall_rebound
from tumblerlab.errors import ConfigError


def test_stiffness_and_damping_follow_the_paper():
    law = ContactLaw(t_c_s=1e-4, restitution=0.87, mu_particle=0.7, mu_wall=0.7)
    gamma = math.log(0.87) / 1e-4
    assert law.gamma_n == pytest.approx(gamma, rel=1e-15)
    m_eff = 2.7e-6
    assert law.normal_stiffness(m_eff) == pytest.approx(m_eff * ((math.pi / 1e-4) ** 2 + gamma ** 2),
                                                        rel=1e-14)
    assert law.tangential_stiffness(m_eff) == pytest.approx(2 / 7 * law.normal_stiffness(m_eff),
                                                            rel=1e-14)
    assert law.normal_damping(m_eff) == pytest.approx(-2 * gamma * m_eff, rel=1e-14)
    assert law.normal_damping(m_eff) > 0  # damping opposes the normal relative velocity
    assert not law.frictionless
    assert ContactLaw(mu_particle=0, mu_wall=0).frictionless
    assert ContactLaw.effective_mass(2.0, 2.0) == 1.0
    assert ContactLaw.effective_mass(2.0) == 2.0


@pytest.mark.parametrize("field, value", [("t_c_s", 0.0), ("restitution", 0.0),
                                          ("restitution", 1.2), ("mu_wall", -0.1),
                                          ("ks_over_kn", float("nan")), ("mu_particle", "x")])
def test_bad_parameters_raise_config_error_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        ContactLaw(**{field: value})


def test_oblique_rebound_regimes():
    law = ContactLaw(t_c_s=1e-4, restitution=0.5, mu_particle=0.2, mu_wall=0.2)
    vt, spin, regime = oblique_wall_rebound(law, 1.0, 3.5 * 0.2 * 1.5 * 1.01, 0.01)
    assert regime == "sliding"
    assert vt == pytest.approx(3.5 * 0.2 * 1.5 * 1.01 - 0.2 * 1.5)
    assert spin == pytest.approx(2.5 * 0.2 * 1.5 / 0.01)
    assert oblique_wall_rebound(law, 1.0, 0.1, 0.01)[2] == "sticking"
    assert oblique_wall_rebound(law, 1.0, 0.8, 0.01)[2] == "partial"


def test_effective_mass_broadcasts_and_treats_infinite_as_a_wall():
    import numpy as np

    got = ContactLaw.effective_mass(np.array([1.0, 2.0]), np.array([1.0, np.inf]))
    np.testing.assert_allclose(got, [0.5, 2.0])
