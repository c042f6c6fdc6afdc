"""Speech Gestures extension root. bpy is imported only inside register(), so that the
repository root stays importable from plain Python (`python -m core ...`)."""


def register():
    from . import gesture_addon

    gesture_addon.register()


def unregister():
    from . import gesture_addon

    gesture_addon.unregister()
