"""Unit conversions at the edges of the library.

Internally skinoptics uses **mm** for lengths, **1/mm** for mua, mus and mus', and **nm** for wavelengths.
Literature tables and MCML use 1/cm and cm; the helpers here are the only place those factors appear.
"""

from __future__ import annotations

import math

__all__ = [
    "LN10",
    "per_cm_to_per_mm",
    "per_mm_to_per_cm",
    "per_m_to_per_mm",
    "cm_to_mm",
    "mm_to_cm",
    "um_to_mm",
    "mm_to_um",
    "molar_decadic_to_mua_per_mm",
    "HB_MOLAR_MASS_G_PER_MOL",
    "WHOLE_BLOOD_HB_G_PER_L",
]

LN10 = math.log(10.0)
#: Molar mass of haemoglobin (tetramer) [g/mol], as used by Prahl's OMLC tables.
HB_MOLAR_MASS_G_PER_MOL = 64500.0
#: Haemoglobin concentration of whole blood [g/L] (Prahl; Jacques 2013).
WHOLE_BLOOD_HB_G_PER_L = 150.0


def per_cm_to_per_mm(x):
    """Convert a coefficient from [1/cm] to [1/mm]."""
    return x / 10.0


def per_mm_to_per_cm(x):
    """Convert a coefficient from [1/mm] to [1/cm]."""
    return x * 10.0


def per_m_to_per_mm(x):
    """Convert a coefficient from [1/m] to [1/mm]."""
    return x / 1000.0


def cm_to_mm(x):
    """Convert a length from [cm] to [mm]."""
    return x * 10.0


def mm_to_cm(x):
    """Convert a length from [mm] to [cm]."""
    return x / 10.0


def um_to_mm(x):
    """Convert a length from [µm] to [mm]."""
    return x / 1000.0


def mm_to_um(x):
    """Convert a length from [mm] to [µm]."""
    return x * 1000.0


def molar_decadic_to_mua_per_mm(eps_per_cm_per_M, conc_g_per_L, molar_mass_g_per_mol):
    """Absorption coefficient [1/mm] from a decadic molar extinction coefficient.

    mua[1/cm] = ln(10) · eps[cm^-1/(mol/L)] · C[g/L] / M[g/mol]; the result is divided by 10 for [1/mm].
    """
    return per_cm_to_per_mm(LN10 * eps_per_cm_per_M * conc_g_per_L / molar_mass_g_per_mol)
