r"""NorSand's equations in triaxial compression, one function each (see :mod:`triaxds.models.norsand`).

Every function works on floats and numpy arrays from Python and can be called from the numba kernel
(``register_jitable``), so that the kernel, the reference implementation and the documentation use one
definition.  Compression positive; stresses in kPa; strains as fractions.

References: Jefferies (1993), Géotechnique 43(1), 91-103, doi:10.1680/geot.1993.43.1.91; Jefferies &
Been (2016), *Soil Liquefaction: A Critical State Approach*, 2nd ed., CRC Press, Ch. 3 and Apps. C-D;
Cheng & Jefferies (2020), "Implementation and verification of NorSand model in general 3D framework",
Geo-Congress 2020, ASCE Geotechnical Special Publication 318, pp. 10-19 (their Eqs. 1-9 are the
equations below written for a general stress state).
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable

#: CSL forms: semi-log e_c = Gamma - lambda ln p' (p' in kPa), or the power law of Eq. 3
SEMILOG, POWER = 0, 1
#: spacing ratio of the yield surface: p' at eta = 0 over p_i (Original Cam Clay shape) [1]
SPACING_RATIO = math.e


@register_jitable
def critical_void_ratio_semilog(p, gamma, lam):
    r"""Semi-log critical state line (Jefferies & Been 2016, Ch. 2; Cheng & Jefferies 2020, Eq. 2).

    .. math:: e_c = \Gamma - \lambda \ln p'

    Parameters
    ----------
    p : mean effective stress p' [kPa]
    gamma : Gamma, e_c at p' = 1 kPa [1]
    lam : lambda, slope on natural log [1] (lambda_10 = lambda ln 10)

    Returns
    -------
    e_c [1]
    """
    return gamma - lam * np.log(p)


@register_jitable
def critical_void_ratio_ns(p, form, c1, c2, xi, p_at):
    r"""Critical void ratio of NorSand's CSL, semi-log (``form = 0``: c1 = Gamma, c2 = lambda) or the power
    law of the paper's Eq. 3 (``form = 1``: c1 = e_ref, c2 = lambda; Li & Wang 1998; the "curved" CSL of
    Jefferies & Been 2016 and Cheng & Jefferies 2020, Eq. 3):

    .. math:: e_c = e_{ref} - \lambda (p'/p_{at})^{\xi}

    Parameters
    ----------
    p : p' [kPa];  form : 0 or 1;  c1, c2 : [1];  xi : [1];  p_at : reference pressure [kPa]

    Returns
    -------
    e_c [1]
    """
    if form == SEMILOG:
        return c1 - c2 * np.log(p)
    return c1 - c2 * (p / p_at) ** xi


@register_jitable
def csl_slope(p, form, c2, xi, p_at):
    r"""Local slope of the CSL on a natural-log axis, :math:`\lambda_{loc} = -de_c/d\ln p'` [1].

    Semi-log: :math:`\lambda`; power law: :math:`\lambda\,\xi\,(p'/p_{at})^{\xi}` (as NorTxl2 computes it
    for its curved CSL).
    """
    if form == SEMILOG:
        return c2 + 0.0 * p
    return c2 * xi * (p / p_at) ** xi


@register_jitable
def image_dilatancy_coefficient(chi_tc, lam, m_tc):
    r"""State-dilatancy coefficient on the image state (Jefferies & Been 2016, App. C; Cheng & Jefferies
    2020, below Eq. 6):

    .. math:: \chi_i = \frac{\chi_{tc}}{1 - \lambda\,\chi_{tc}/M_{tc}}

    so that the maximum dilatancy :math:`D_{min} = \chi_i \psi_i` of the model reproduces the measured
    :math:`D_{min} = \chi_{tc}\,\psi` of drained tests.  ``lam`` is the natural-log slope of the CSL.
    """
    return chi_tc / (1.0 - lam * chi_tc / m_tc)


@register_jitable
def image_stress_ratio(psi_i, m_tc, n, chi_i):
    r"""Critical stress ratio at the image state in triaxial compression (Jefferies & Been 2016, App. C;
    Cheng & Jefferies 2020, Eq. 6 with M = M_tc):

    .. math:: M_i = M_{tc}\left(1 - \frac{\chi_i N |\psi_i|}{M_{tc}}\right)

    Parameters
    ----------
    psi_i : image state parameter e - e_c(p_i) [1];  m_tc : M_tc [1];  n : N, volumetric coupling [1];
    chi_i : [1]
    """
    return m_tc - n * chi_i * np.abs(psi_i)


@register_jitable
def yield_function(p, q, p_i, m_i):
    r"""NorSand's yield surface (Original Cam Clay shape; Jefferies 1993; Jefferies & Been 2016, Ch. 3;
    Cheng & Jefferies 2020, Eq. 5), as f <= 0 inside:

    .. math:: f = \frac{q}{p'} - M_i\left(1 + \ln\frac{p_i}{p'}\right)

    Parameters
    ----------
    p, q : p' and q [kPa];  p_i : image stress [kPa];  m_i : M_i [1]

    Returns
    -------
    f [1]
    """
    return q / p - m_i * (1.0 + np.log(p_i / p))


@register_jitable
def plastic_dilatancy(eta, m_i):
    r"""Flow rule: normality to the yield surface gives the stress-dilatancy relation (Jefferies & Been
    2016, Ch. 3):

    .. math:: D^p = \frac{d\varepsilon_v^p}{d\varepsilon_q^p} = M_i - \eta
    """
    return m_i - eta


@register_jitable
def maximum_image_stress(p, psi_i, m_i, chi_i):
    r"""Hardening limit, the image stress at maximum dilatancy :math:`D_{min} = \chi_i\psi_i` (Jefferies &
    Been 2016, Ch. 3; Cheng & Jefferies 2020, after Eq. 8; :math:`M_{i,tc} = M_i` in compression):

    .. math:: p_{i,max} = p' \exp\left(-\frac{\chi_i \psi_i}{M_{i,tc}}\right)

    Returns
    -------
    p_i,max [kPa]
    """
    return p * np.exp(-chi_i * psi_i / m_i)


@register_jitable
def hardening_modulus(psi, h0, h_y, h_floor):
    r"""Plastic hardening modulus, linear in the state parameter (Jefferies & Been 2016, Ch. 3):

    .. math:: H = H_0 - H_y \psi, \qquad H \ge H_{floor}

    with the lower cut-off :math:`H_{floor}` = 10 of NorTxl2 (Jefferies, Shuttle & Been 2015) [1].
    """
    return np.maximum(h0 - h_y * psi, h_floor)


@register_jitable
def hardening_rate(p, p_i, p_i_max, h):
    r"""Hardening law in triaxial compression (:math:`M_i/M_{i,tc} = 1`; Jefferies & Been 2016, Ch. 3 and
    App. D; Cheng & Jefferies 2020, Eq. 8 without the softening and principal-stress-rotation terms):

    .. math:: \frac{dp_i}{d\varepsilon_q^p} = H \,\frac{p'}{p_i}\,(p_{i,max} - p_i)

    Returns
    -------
    dp_i / d eps_q^p [kPa]
    """
    return h * (p / p_i) * (p_i_max - p_i)


@register_jitable
def limiting_stress_ratio(m_i, psi_i, chi_i):
    r"""Stress ratio at the hardening limit, :math:`\eta_L = M_i - \chi_i\psi_i` (:math:`= M_i (1 - D_{min}/
    M_{i,tc})`, NorTxl2) [1]; in drained compression the peak stress ratio of the image condition."""
    return m_i - chi_i * psi_i


@register_jitable
def cap_softening_rate(eta, eta_l, cf, dp_dl, p):
    r"""Cap-softening term of the hardening law, per unit image stress (Jefferies & Been 2016, Section
    D.7.2, Eq. D.58 as cited by NorTxl2; Cheng & Jefferies 2020, Eq. 9):

    .. math:: \frac{1}{p_i}\frac{dp_i}{d\varepsilon_q^p}\Big|_S = \frac{\eta}{\eta_L}\,
              \frac{1}{1 + \chi_i\lambda/M_{tc}}\;\frac{1}{p'}\frac{dp'}{d\varepsilon_q^p}

    where :math:`dp'/d\varepsilon_q^p = -K D^p` in undrained loading (NorTxl2 applies it there only: its
    pore fluid stiffness is zero in drained tests).  ``cf`` is the consistency factor
    :math:`1/(1 + \chi_i\lambda/M_{tc})`.
    """
    return eta / eta_l * cf * dp_dl / p


@register_jitable
def shear_modulus(p, g_ref, m, p_ref):
    r"""Elastic shear modulus (Jefferies & Been 2016, Ch. 3; Cheng & Jefferies 2020, Eq. 1):

    .. math:: G = G_{ref}\,(p'/p_{ref})^m

    ``m = 1`` is the constant rigidity :math:`I_r = G/p'` of Jefferies (1993) with
    :math:`G_{ref} = I_r p_{ref}`.

    Returns
    -------
    G [kPa]
    """
    if m == 1.0:
        return g_ref * p / p_ref
    if m == 0.5:
        return g_ref * np.sqrt(p / p_ref)
    return g_ref * (p / p_ref) ** m


@register_jitable
def bulk_to_shear_ratio(nu):
    r"""K/G of isotropic elasticity, :math:`2(1+\nu)/(3(1-2\nu))` (Cheng & Jefferies 2020, Eq. 1) [1]."""
    return 2.0 * (1.0 + nu) / (3.0 * (1.0 - 2.0 * nu))


@register_jitable
def initial_image_stress(p0, eta0, m_i, ocr):
    r"""Image stress of the initial yield surface through the start state, pushed out by the
    over-consolidation ratio R on the image stress (NorTxl2; Cheng & Jefferies 2020, "OCR"):

    .. math:: p_{i,0} = R\,p'_0 \exp(\eta_0/M_i - 1)

    (for an isotropic start, eta_0 = 0: :math:`p_{i,0} = R p'_0 / e`).
    """
    return ocr * p0 * np.exp(eta0 / m_i - 1.0)


__all__ = [
    "POWER",
    "SEMILOG",
    "SPACING_RATIO",
    "bulk_to_shear_ratio",
    "cap_softening_rate",
    "critical_void_ratio_ns",
    "critical_void_ratio_semilog",
    "csl_slope",
    "hardening_modulus",
    "hardening_rate",
    "image_dilatancy_coefficient",
    "image_stress_ratio",
    "initial_image_stress",
    "limiting_stress_ratio",
    "maximum_image_stress",
    "plastic_dilatancy",
    "shear_modulus",
    "yield_function",
]
