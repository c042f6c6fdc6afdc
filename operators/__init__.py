"""Thin operators: they collect parameters and delegate to gesture_addon."""
import bpy

from . import directing, generate, mapping, result, runtime

classes = generate.classes + directing.classes + mapping.classes + result.classes + runtime.classes
register, _unregister = bpy.utils.register_classes_factory(classes)


def unregister():
    _unregister()
    from ..gesture_addon import runner

    runner.stop_worker()  # the persistent worker process goes with the add-on
