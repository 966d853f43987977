"""The paper's closed-form equations, one function each.

Every function works on floats and numpy arrays from Python, and can be called from numba-compiled
kernels (``register_jitable``), so that the models, the fits and the figures evaluate the same code.

Reference: Li, Liu, Dano & Hicher, "Grading-Dependent Behavior of Granular Materials: From Discrete
to Continuous Modeling", J. Eng. Mech.  Equation numbers are the paper's.  Stresses in kPa.
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable

#: atmospheric (reference) pressure of the paper [kPa]
P_AT = 101.3
#: CSL exponent xi of Eq. 3 used throughout the paper [1]
XI_PAPER = 0.9
#: the parameters of the grading law (Eq. 4, :func:`grading_law`) of each CSL parameter: e_ref (Eq. 4a)
#: and lambda (Eq. 4b); the one place these names are defined
GRADING_LAW_OF = {"e_ref": ("a_e", "b_e", "c_e"), "lambda": ("a_lambda", "b_lambda", "c_lambda")}
#: the six parameters of the grading law, Eq. 4a then Eq. 4b
GRADING_LAW_NAMES = GRADING_LAW_OF["e_ref"] + GRADING_LAW_OF["lambda"]


@register_jitable
def critical_void_ratio(p, e_ref, lam, xi=XI_PAPER, p_at=P_AT):
    r"""Critical-state void ratio, Eq. 3 (Li & Wang 1998).

    .. math:: e_c = e_{ref} - \lambda \, (p'/p_{at})^{\xi}

    Parameters
    ----------
    p : mean effective stress p' [kPa]
    e_ref : reference void ratio (e_c at p' = 0) [1]
    lam : CSL slope parameter lambda [1]
    xi : CSL exponent [1] (0.9 in the paper)
    p_at : reference pressure [kPa] (101.3)

    Returns
    -------
    e_c [1]
    """
    return e_ref - lam * (p / p_at) ** xi


@register_jitable
def grading_law(cu, a, b, c):
    r"""Grading dependence of a CSL parameter, Eq. 4a/4b.

    .. math:: y(C_u) = a + b \exp(-c\, C_u)

    used for :math:`e_{ref}` (``a_e, b_e, c_e``, Eq. 4a) and :math:`\lambda`
    (``a_lambda, b_lambda, c_lambda``, Eq. 4b).

    Parameters
    ----------
    cu : coefficient of uniformity C_u [1]
    a, b : [1]
    c : [1]
    """
    return a + b * np.exp(-c * cu)


@register_jitable
def stress_ratio_from_friction(phi_deg):
    r"""Triaxial-compression stress ratio from a friction angle.

    .. math:: M = \frac{6 \sin\phi}{3 - \sin\phi}

    Parameters
    ----------
    phi_deg : friction angle [degrees]

    Returns
    -------
    M = q/p' [1]
    """
    s = np.sin(np.radians(phi_deg))
    return 6.0 * s / (3.0 - s)


@register_jitable
def friction_from_stress_ratio(m):
    r"""Friction angle from the triaxial-compression stress ratio (inverse of
    :func:`stress_ratio_from_friction`).

    .. math:: \sin\phi = \frac{3 M}{6 + M}

    Parameters
    ----------
    m : stress ratio M = q/p' [1]

    Returns
    -------
    phi [degrees]
    """
    return np.degrees(np.arcsin(3.0 * m / (6.0 + m)))


#: the constant of the void-ratio function (E_RICHART - e)^2 / (1 + e) of the elastic moduli (Eqs. 6-7;
#: Richart et al. 1970): the function has its minimum there, so it also bounds the void ratios a model that
#: uses it accepts
E_RICHART = 2.97


@register_jitable
def elastic_modulus(k0, e, p, n, p_at=P_AT):
    r"""Hypoelastic modulus of Eqs. 6-7 (Richart et al. 1970).

    .. math:: G = G_0\, p_{at} \frac{(2.97-e)^2}{1+e} \left(\frac{p'}{p_{at}}\right)^n

    and the same with :math:`K_0` for K.  :math:`G_0`, :math:`K_0` are dimensionless (docs/science.md, "Model-Cu":
    the usual convention of this model family; Table 3 prints "kPa").

    Parameters
    ----------
    k0 : G0 or K0 [1]
    e : void ratio [1]
    p : mean effective stress [kPa]
    n : pressure exponent [1]

    Returns
    -------
    modulus [kPa]
    """
    return k0 * p_at * (E_RICHART - e) ** 2 / (1.0 + e) * (p / p_at) ** n


@register_jitable
def peak_friction_angle(e, e_c, phi_mu_deg):
    r"""Peak (interlocking) friction angle, Eq. 11 (Biarez & Hicher 1997).

    .. math:: \tan\phi_p = \frac{e_c}{e} \tan\phi_\mu

    Parameters
    ----------
    e : current void ratio [1]
    e_c : critical void ratio at the current p' [1]
    phi_mu_deg : intergranular / critical friction angle [degrees]

    Returns
    -------
    phi_p [degrees]
    """
    return np.degrees(np.arctan(e_c / e * np.tan(np.radians(phi_mu_deg))))


@register_jitable
def phase_transformation_angle(e, e_c, phi_mu_deg):
    r"""Phase-transformation friction angle, Eq. 12.

    .. math:: \tan\phi_{pt} = \frac{e}{e_c} \tan\phi_\mu

    Parameters
    ----------
    e : current void ratio [1]
    e_c : critical void ratio at the current p' [1]
    phi_mu_deg : [degrees]

    Returns
    -------
    phi_pt [degrees]
    """
    return np.degrees(np.arctan(e / e_c * np.tan(np.radians(phi_mu_deg))))


@register_jitable
def specific_volume_csl_ig(p, v_ref, dv, p_ref, beta):
    r"""Critical specific volume of Model-Ig, Eq. 13 (Muir Wood et al. 2010).

    .. math:: v_{cs} = (v_{ref} - \Delta v) + \Delta v \exp[-(p'/p_{ref})^{\beta}]

    Parameters
    ----------
    p : mean effective stress [kPa]
    v_ref : specific volume of the CSL at p' = 0 [1]
    dv : Delta v [1]
    p_ref : reference stress [kPa] (the paper's p_cs; triaxds keeps p_cs for p' at critical state)
    beta : shape exponent [1]

    Returns
    -------
    v_cs = 1 + e_cs [1]
    """
    return (v_ref - dv) + dv * np.exp(-((p / p_ref) ** beta))


@register_jitable
def reference_volume_ig(i_g, v0, v_g, dv):
    r"""Reference specific volume of Model-Ig from the grading index, Eq. 14.

    .. math:: v_{ref} = v_0 - v_g I_g + \Delta v

    Parameters
    ----------
    i_g : grading index I_g [1]
    v0, v_g, dv : [1]
    """
    return v0 - v_g * i_g + dv


@register_jitable
def void_ratio_from_strain(e0, eps_v):
    r"""Void ratio from the initial void ratio and the volumetric strain (small strain, compression positive).

    .. math:: e = e_0 - (1 + e_0)\, \varepsilon_v

    the volume of solids being constant: :math:`\varepsilon_v = -\Delta V / V_0 = (e_0 - e)/(1 + e_0)`.

    Parameters
    ----------
    e0 : initial void ratio [1]
    eps_v : volumetric strain [1], compression positive

    Returns
    -------
    e [1]
    """
    return e0 - (1.0 + e0) * eps_v


@register_jitable
def volumetric_strain_from_void_ratio(e, e0):
    r"""Volumetric strain from the void ratio, the inverse of :func:`void_ratio_from_strain`.

    .. math:: \varepsilon_v = (e_0 - e) / (1 + e_0)

    Parameters
    ----------
    e : void ratio [1]
    e0 : initial void ratio [1]

    Returns
    -------
    eps_v [1], compression positive
    """
    return (e0 - e) / (1.0 + e0)


__all__ = [
    "GRADING_LAW_NAMES",
    "GRADING_LAW_OF",
    "P_AT",
    "XI_PAPER",
    "critical_void_ratio",
    "elastic_modulus",
    "friction_from_stress_ratio",
    "grading_law",
    "peak_friction_angle",
    "phase_transformation_angle",
    "reference_volume_ig",
    "specific_volume_csl_ig",
    "stress_ratio_from_friction",
    "void_ratio_from_strain",
    "volumetric_strain_from_void_ratio",
]
