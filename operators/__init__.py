"""Thin operators: they collect parameters and delegate to gesture_addon."""
from . import generate, mapping, runtime

modules = (generate, mapping, runtime)
classes = tuple(cls for module in modules for cls in module.classes)
