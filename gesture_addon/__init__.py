"""Blender side of the add-on: registration order of properties, operators and panels."""


def register():
    from .registration import register as _register

    _register()


def unregister():
    from .registration import unregister as _unregister

    _unregister()
