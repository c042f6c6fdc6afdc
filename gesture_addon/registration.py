"""Registration of everything, in order: properties, preferences, operators, panels.
unregister() removes exactly what register() added (enable/disable twice leaves nothing)."""
import bpy

from . import preferences, properties
from .. import operators, ui

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(operators.classes + ui.classes)


def register():
    properties.register()
    preferences.register()
    _register_classes()


def unregister():
    _unregister_classes()
    preferences.unregister()
    properties.unregister()
