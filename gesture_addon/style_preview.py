"""What the Style Reference panel shows: the reference Action's measured statistics (core.pipeline.style)
next to those of the strip's last take and the target the current settings aim at.

draw() never waits: it asks `references.lookup()`, which answers from a cache. A reference not
measured yet is read from the scene by a timer on the main thread (bpy) and measured in a daemon
thread (numpy only, no torch), like the runtime probe of runner.py; under `blender -b` there are
no timers and `measure_now()` does both at once. The last take's statistics come with the take
(job.TakeResult) and are saved on its Action (`record_take`), so they survive saving the file.
"""
import json
import textwrap
import threading
from dataclasses import dataclass, field

import bpy
import numpy as np

from . import compat, keyframes, rig
from .job import reference_statistics
from ..core.errors import GestureError
from ..core.motion.joints import BODY_JOINTS, BODY_PARENTS
from ..core.pipeline.style import BALANCE_FLOOR, STYLE_JERK_LIMIT, expected_statistics

TAG_STYLE = "gesture_style"   # on a take's Action: JSON of its statistics and the settings that made it
ARM_CHAIN = ("RightArm", "RightForeArm", "RightHand")
WRAP = 44                     # characters per line of a note in the sidebar


@dataclass
class Reference:
    """A reference's statistics, or why there are none ("measuring", "problem")."""
    state: str                     # "ready" | "measuring" | "problem"
    statistics: dict = field(default_factory=dict)
    message: str = ""              # the problem, or what the reference is ("on rig X, 3.2 s")
    calm: bool = False             # it barely moves: calm gestures

    @property
    def ready(self) -> bool:
        return self.state == "ready"


def _fingerprint(action) -> tuple:
    """Changes when the Action's keys do (values included), cheap enough for draw()."""
    curves = compat.action_fcurves(action)
    total = 0.0
    count = 0
    for curve in curves:
        points = curve.keyframe_points
        values = np.empty(2 * len(points))
        points.foreach_get("co", values)
        total += float(values.sum())
        count += len(points)
    return (len(curves), count, round(total, 9), tuple(action.frame_range))


def _key(scene, action, fallback) -> tuple:
    rate = scene.render.fps / scene.render.fps_base
    return (action.name, action.session_uid, _fingerprint(action), rate,
            getattr(fallback, "name", ""))


def _read(scene, action, fallback):
    """Main thread: the Action's channels and its rig's mapping, or a Reference saying what is wrong."""
    style_rig = rig.find_action_rig(action, fallback=fallback)
    if style_rig is None:
        return Reference("problem", message=f"No armature in this file uses the bones of {action.name!r}.")
    skeleton = _model_skeleton()
    mapping = {b: j for j, b in rig.mapping_for(style_rig, skeleton).items()}
    if not mapping:
        return Reference("problem", message=f"The bones of {style_rig.name!r} match no model joint: "
                                            "fill in its Bone Mapping.")
    rate = scene.render.fps / scene.render.fps_base
    source = rig.read_action(action, style_rig, fps=rate)
    return source, mapping, style_rig.name


def _measure(source, mapping, rig_name) -> Reference:
    """Any thread (numpy only)."""
    stats = reference_statistics(source, mapping)
    seconds = (len(next(iter(source.values.values()))) - 1) / source.fps
    calm = stats["right_speed"] < BALANCE_FLOOR and stats["left_speed"] < BALANCE_FLOOR
    return Reference("ready", stats, f"on {rig_name!r}, {seconds:.1f} s", calm)


def _model_skeleton():
    from types import SimpleNamespace

    return SimpleNamespace(names=list(BODY_JOINTS), parents=list(BODY_PARENTS))


def _problem(error) -> Reference:
    if isinstance(error, GestureError):
        text = str(error)
        return Reference("problem", message=text[:1].upper() + text[1:])
    return Reference("problem", message=f"This Action cannot be measured ({type(error).__name__}).")


class ReferenceCache:
    """Reference statistics by (Action, its keys, scene rate, fallback rig), filled off draw()."""

    def __init__(self):
        self._lock = threading.Lock()
        self._results = {}
        self._queued = {}     # key -> (scene name, action name, fallback name): to read on the main thread
        self._threads = []

    def lookup(self, scene, action, fallback=None) -> Reference:
        """For draw(): the cached result, else "measuring" and the reading scheduled."""
        key = _key(scene, action, fallback)
        with self._lock:
            found = self._results.get(key)
            if found is None and key not in self._queued:
                self._queued[key] = (scene.name, action.name, getattr(fallback, "name", ""))
                if not bpy.app.background:
                    bpy.app.timers.register(self._read_queued, first_interval=0.0)
        return found or Reference("measuring", message="measuring the reference...")

    def measure_now(self, scene, action, fallback=None) -> Reference:
        """Read and measure synchronously (scripts, `blender -b`, tests)."""
        key = _key(scene, action, fallback)
        try:
            read = _read(scene, action, fallback)
            result = read if isinstance(read, Reference) else _measure(*read)
        except Exception as error:  # noqa: BLE001 - shown in the panel as a note, never raised in draw
            result = _problem(error)
        with self._lock:
            self._results[key] = result
            self._queued.pop(key, None)
        return result

    def _read_queued(self):
        """Timer, main thread: read every queued Action and measure it in a daemon thread."""
        with self._lock:
            queued, self._queued = dict(self._queued), {}
        for key, (scene_name, action_name, fallback_name) in queued.items():
            scene, action = bpy.data.scenes.get(scene_name), bpy.data.actions.get(action_name)
            if scene is None or action is None:
                continue
            try:
                read = _read(scene, action, bpy.data.objects.get(fallback_name) if fallback_name else None)
            except Exception as error:  # noqa: BLE001
                read = _problem(error)
            if isinstance(read, Reference):
                self._store(key, read)
                continue
            thread = threading.Thread(target=self._measure_into, args=(key, read), daemon=True,
                                      name="gesture style reference")
            self._threads.append(thread)
            thread.start()
        return None   # the timer runs once

    def _measure_into(self, key, read):
        try:
            result = _measure(*read)
        except Exception as error:  # noqa: BLE001
            result = _problem(error)
        self._store(key, result)

    def _store(self, key, result):
        with self._lock:
            self._results[key] = result
        _redraw()

    def join(self, timeout=None):
        for thread in list(self._threads):
            thread.join(timeout)

    def clear(self):
        with self._lock:
            self._results.clear()
            self._queued.clear()


def _redraw():
    """Ask the sidebars to redraw (from a thread: through a timer on the main thread)."""
    def tag():
        for window in getattr(bpy.context.window_manager, "windows", []):
            for area in window.screen.areas:
                if area.type == "VIEW_3D":
                    area.tag_redraw()
        return None

    if not bpy.app.background:
        bpy.app.timers.register(tag, first_interval=0.0)


references = ReferenceCache()


# --- the last take ---------------------------------------------------------------------------

def record_take(action, result, job, style_name: str) -> None:
    """Save a take's statistics and what made it on its Action (generate.finish)."""
    if result.statistics is None:
        return
    action[TAG_STYLE] = json.dumps({
        "output": result.statistics, "plain": result.plain_statistics or result.statistics,
        "style": style_name if job.style is not None else "", "strength": float(job.style_strength),
        "generator": job.generator, "seed": int(job.seed)})


def take_record(action) -> dict | None:
    text = action.get(TAG_STYLE) if action is not None else None
    try:
        return json.loads(text) if isinstance(text, str) else None
    except ValueError:
        return None


def last_take(obj, strip_name):
    """(take label, record) of the playing take of the strip's result on `obj`, or None."""
    if obj is None or not strip_name:
        return None
    takes = keyframes.result_takes(obj, strip_name)
    take = next((t for t in takes if t.active), takes[0] if takes else None)
    record = take_record(take.action) if take is not None else None
    return (take.label, record) if record is not None else None


def arm_length(obj) -> float | None:
    """Length (m) of the rig's right arm along its mapped shoulder, elbow and wrist bones."""
    if obj is None or obj.type != "ARMATURE":
        return None
    mapping = rig.mapping_for(obj, _model_skeleton())
    if not all(j in mapping for j in ARM_CHAIN):
        return None
    heads = [np.array(obj.data.bones[mapping[j]].head_local) for j in ARM_CHAIN]
    scale = float(np.mean(np.abs(np.array(obj.matrix_world.to_scale()))))
    length = scale * sum(float(np.linalg.norm(b - a)) for a, b in zip(heads, heads[1:]))
    return length if length > 1e-6 else None


# --- the table the panel draws ---------------------------------------------------------------

DISPLAY = {
    "height": ("Hand height", "arm lengths"),
    "speed": ("Hand speed", "m/s"),
    "range": ("Hand range", "m"),
    "balance": ("Right/left", "% right hand"),
}


def display_rows(stats: dict, arm_length_m: float) -> list:
    """[(label, value, unit)] in units a user reads: speeds and ranges in metres on an arm of
    `arm_length_m` (the rig's), height in arm lengths above the shoulder, balance as the right
    hand's share."""
    return [
        (DISPLAY["height"][0], round(stats["height"], 2), DISPLAY["height"][1]),
        (DISPLAY["speed"][0], round(stats["speed"] * arm_length_m, 2), DISPLAY["speed"][1]),
        (DISPLAY["range"][0], round(stats["range"] * arm_length_m, 2), DISPLAY["range"][1]),
        (DISPLAY["balance"][0], round(50 * (1 + stats["balance"])), DISPLAY["balance"][1]),
    ]


@dataclass
class Table:
    columns: list                     # column titles after the statistic's name
    rows: list                        # [(label with unit, [value text per column])]
    notes: list                       # [(text, icon)]


def _cells(stats, arm):
    return display_rows(stats, arm or 1.0)


def _units(arm) -> dict:
    return {} if arm else {"m/s": "arm lengths/s", "m": "arm lengths"}


def panel_table(scene, settings, obj, strip_name) -> Table | None:
    """What the Style Reference panel shows for the scene's settings; None without a reference."""
    action = settings.style_action
    if action is None:
        return None
    reference = references.lookup(scene, action, obj)
    notes = []
    if not reference.ready:
        icon = "TIME" if reference.state == "measuring" else "INFO"
        return Table([], [], [(reference.message, icon)])
    arm = arm_length(obj)
    units = _units(arm)
    columns = [("Reference", reference.statistics)]
    notes.append((f"Reference {action.name!r} {reference.message}.", "ACTION"))
    if reference.calm:
        notes.append(("The reference barely moves: the gestures will be calm.", "INFO"))
    take = last_take(obj, strip_name)
    if take is not None:
        label, record = take
        columns += [("No style", record["plain"]), ("Last take", record["output"])]
        if settings.style_strength > 0:
            columns.append(("Target", expected_statistics(record["plain"], reference.statistics,
                                                          settings.style_strength)))
        made = (f"style {record['style']!r} at {record['strength']:.2f}" if record["style"] else "no style")
        notes.append((f"Last take: {label} of {strip_name!r}, {record['generator']}, {made}; "
                      "No style: the same take without it.", "INFO"))
        if settings.style_strength > 0:
            notes.append((f"Target: what Generate aims at with this reference at strength "
                          f"{settings.style_strength:.2f}.", "INFO"))
            notes.append(("A hand is sped up only as far as it stays smooth (jerk at most "
                          f"{STYLE_JERK_LIMIT:g}x the take without style).", "INFO"))
    else:
        notes.append(("Generate to see the output's numbers next to the reference's.", "INFO"))
    notes.append(("Hand height: arm lengths above the shoulder (-1: hanging down).", "INFO"))
    if not arm:
        notes.append(("Speeds and ranges in arm lengths: map the rig's right arm to see metres.", "INFO"))
    table_rows = []
    per_column = [_cells(stats, arm) for _, stats in columns]
    for i, (name, _value, unit) in enumerate(per_column[0]):
        unit = units.get(unit, unit)
        table_rows.append((f"{name} ({unit})", [_format(cells[i][1]) for cells in per_column]))
    return Table([title for title, _ in columns], table_rows, notes)


def _format(value) -> str:
    return f"{value:d}" if isinstance(value, int) else f"{value:.2f}"


def wrapped(text: str) -> list:
    return textwrap.wrap(text, WRAP) or [""]
