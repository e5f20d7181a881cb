"""Layered tissue model: layers, lesion, skin stack, phantoms and the optical properties the solvers use."""

from .layers import LAYER_FIELDS, Layer, Lesion
from .model import LESION_MAPS, SkinModel
from .phantoms import list_phantoms, load_phantom, phantom_from_dict
from .population import list_populations, load_population, patient_model, sample_patients
from .properties import OpticalProperties

__all__ = [
    "OpticalProperties",
    "Layer",
    "Lesion",
    "SkinModel",
    "load_phantom",
    "list_phantoms",
    "phantom_from_dict",
    "LAYER_FIELDS",
    "LESION_MAPS",
    "sample_patients",
    "patient_model",
    "list_populations",
    "load_population",
]
