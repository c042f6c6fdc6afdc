"""Run in a fresh interpreter: install the built zip the way a user does, enable, disable and
re-enable twice, and print a JSON report. Separate process because BLENDER_USER_RESOURCES must be
set before bpy is imported and an installed extension must not leak into other tests."""
import json
import sys

import bpy
import addon_utils

MODULE = "bl_ext.user_default.gesture_addon"
WATCHED_TYPES = ("Scene", "Object", "Armature", "Action", "WindowManager")


def snapshot():
    return {
        "types": sorted(name for name in dir(bpy.types)),
        "props": {t: sorted(getattr(bpy.types, t).bl_rna.properties.keys()) for t in WATCHED_TYPES},
        "ops": sorted(dir(bpy.ops.anim)),
    }


def gesture_panels():
    # __subclasses__ also lists classes that were unregistered but are still alive in memory
    return sorted(cls.__name__ for cls in bpy.types.Panel.__subclasses__()
                  if cls.is_registered and getattr(cls, "bl_category", "") == "Gesture"
                  and getattr(cls, "bl_space_type", "") == "VIEW_3D")


def is_enabled():
    return addon_utils.check(MODULE)[1]


def main(zip_path):
    report = {"errors": []}
    before = snapshot()
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    report["enabled_after_install"] = is_enabled()
    enabled = snapshot()
    report["new_types"] = sorted(set(enabled["types"]) - set(before["types"]))
    report["new_props"] = {t: sorted(set(enabled["props"][t]) - set(before["props"][t])) for t in WATCHED_TYPES}
    report["has_generate_operator"] = hasattr(bpy.ops.anim, "gesture_generate") and \
        "gesture_generate" in enabled["ops"]
    report["panels"] = gesture_panels()
    report["cycles"] = []
    for _ in range(2):
        addon_utils.disable(MODULE, default_set=True)
        off = snapshot()
        leftover_types = sorted(set(off["types"]) - set(before["types"]))
        leftover_props = {t: sorted(set(off["props"][t]) - set(before["props"][t])) for t in WATCHED_TYPES}
        disabled = not is_enabled()
        panels_when_off = gesture_panels()
        addon_utils.enable(MODULE, default_set=True)
        on = snapshot()
        report["cycles"].append({
            "disabled": disabled,
            "leftover_types": leftover_types,
            "leftover_props": {t: p for t, p in leftover_props.items() if p},
            "panels_when_off": panels_when_off,
            "enabled_again": is_enabled(),
            "same_as_first_enable": on == enabled,
        })
    print("REPORT " + json.dumps(report))


if __name__ == "__main__":
    main(sys.argv[-1])
