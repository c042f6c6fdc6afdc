"""Panels and UI lists of the Gesture sidebar tab."""
import bpy

from . import panel

classes = panel.classes
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    from ..gesture_addon import runner

    if not bpy.app.background:   # the model loads in the background while the user sets up
        bpy.app.timers.register(runner.preload_scene_generator, first_interval=0.5)


def unregister():
    from ..gesture_addon import runner

    if bpy.app.timers.is_registered(runner.preload_scene_generator):
        bpy.app.timers.unregister(runner.preload_scene_generator)
    _unregister()
