"""Meshes, the `BlendshapeModel` type, landmarks and the paper's key-shape pipeline (the lowest layer)."""

from .errors import InputError
from .landmarks import Landmarks, load_landmarks, save_landmarks
from .model import BlendshapeModel

__all__ = ["BlendshapeModel", "InputError", "Landmarks", "load_landmarks", "save_landmarks"]
