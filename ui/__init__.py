"""Panels and UI lists of the Gesture sidebar tab."""
from . import panel

classes = panel.classes
