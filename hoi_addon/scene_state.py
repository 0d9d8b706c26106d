"""The state of the scene, section by section, for the sidebar (issue #7): what is there, what is
trained, what is stale, and what to do next.

The panels only draw what these functions return (``panels/sidebar.py``); nothing here draws.
Each ``*_state(context)`` returns a :class:`SectionState`: lines (text, icon), a one-line hint
naming the next step, and the pictures (PNG files that exist) the section offers.

What counts as what (``shared/spec/scene.md`` and the operators' own conventions):

* a **recording** is imported when a HOI hand or point cloud carries ``hoi_recording``; its
  frames, rate and channels are read from the file (opened once, shared with the point-cloud
  handler: ``pointcloud.recording_for``);
* a hand is **tracked** when an Action ``HOI_<rig>_tracked_<n>`` (written by ``hoi.track_hand``)
  exists for it;
* an object is **trained** when its ``hoi_model`` names an existing model file; the model is
  **stale** when one of its demonstrations (the model's ``sources``) is newer than the file and
  its content differs from what the model recorded of it (``source_digests``);
* a hand is **synthesized** when its Action carries ``hoi_synthesis_inputs`` (written by
  ``hoi.synthesize_hand``): the :func:`synthesis_fingerprint` of the inputs it was made from.
  It is **stale** when the fingerprint of the scene now differs: the object's keys, its
  articulation, its contact empties, its meshes, its model file, the hand or the frame range
  changed since.

The fingerprint hashes the animation *data* (keyframes, handles, interpolation, drivers, the
values of channels that are not keyed), never evaluated values, so it costs no frame change and
does not change when the current frame does. A driver's own inputs (another object's keys) are
not followed: an edit there is not seen (docs/sidebar.md).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core.animation import source_from_file
from ..core.files import file_sha256
from .actions import ACTION_PREFIX
from .grasping import PROP_GRASP_METRICS, PROP_PAIR, PROP_PRIOR
from .pointcloud import PROP_RECORDING, recording_for, resolve_path
from .rig import PROP_ANATOMY, find_hands, is_hoi_hand
from .scene_input import (
    ARTICULATION_PREFIX, PROP_CONTACT, PROP_MODEL, PROP_SEGMENT, find_objects, find_pairing,
)

#: custom properties on an Action written by the synthesis (and by the live preview)
PROP_INPUTS = "hoi_synthesis_inputs"      # str: synthesis_fingerprint of the inputs
PROP_SYNTH_OBJECT = "hoi_synthesis_object"  # str: the object the hand was synthesized for
PROP_PREVIEW = "hoi_live_preview"          # str: the rig whose live preview the Action is

TRACKED_INFIX = "_tracked"

#: (state, icon) of a hand's synthesized Action
NO_SYNTHESIS, CURRENT, STALE, PREVIEW = "none", "current", "stale", "preview"


@dataclass
class Picture:
    """A PNG the sidebar offers: label shown on the button, absolute path."""
    label: str
    path: str


@dataclass
class SectionState:
    """What one sidebar section shows: lines [(text, icon)], a one-line hint, pictures."""
    lines: list = field(default_factory=list)
    hint: str = ""
    pictures: list = field(default_factory=list)

    def add(self, text: str, icon: str = 'NONE') -> None:
        self.lines.append((text, icon))


# -- files ------------------------------------------------------------------------------------
def _abspath(value) -> str | None:
    if not isinstance(value, str) or not value.strip():
        return None
    return resolve_path(value)


def _mtime(path) -> float | None:
    try:
        return os.stat(path).st_mtime
    except (OSError, TypeError, ValueError):
        return None


_digest_cache: dict = {}  # path -> ((mtime, size), SHA-256): a source is hashed once per change


def _changed_since(source, stamp: float, recorded: str | None) -> bool:
    """Whether the demonstration file ``source`` changed after a model written at ``stamp`` (s).

    A file newer than the model changed if its content differs from the ``recorded`` SHA-256 (a
    copy or a git checkout gives an unchanged file a new time); a model without digests (written
    before they were recorded) has only the time to go by.
    """
    mtime = _mtime(source)
    if mtime is None or mtime <= stamp:
        return False
    if recorded is None:
        return True
    try:
        key = (mtime, os.path.getsize(source))
        cached = _digest_cache.get(source)
        if cached is None or cached[0] != key:
            cached = _digest_cache[source] = (key, file_sha256(source))
    except OSError:
        return False  # gone or unreadable since the stat: nothing newer to train from
    return cached[1] != recorded


def _blend_dir() -> str | None:
    return os.path.dirname(bpy.data.filepath) if bpy.data.filepath else None


def _blend_stem() -> str | None:
    return os.path.splitext(os.path.basename(bpy.data.filepath))[0] if bpy.data.filepath else None


def find_pictures(names, folders) -> list:
    """Absolute paths of the files ``names`` (basenames) that exist in one of ``folders`` (and
    their ``plots`` subfolder), each name once (the first folder that has it), in ``names`` order."""
    out, seen = [], set()
    places = []
    for folder in folders:
        if folder:
            places += [folder, os.path.join(folder, "plots")]
    for name in names:
        for folder in places:
            path = os.path.normpath(os.path.join(folder, name))
            if name not in seen and os.path.isfile(path):
                out.append(path)
                seen.add(name)
    return out


# -- recordings -------------------------------------------------------------------------------
#: channel topics of a HOI recording -> what the sidebar calls them (shared/spec/recording.md)
CHANNEL_NAMES = (
    ("/camera/depth", "depth"), ("/camera/color", "color"), ("/hand/keypoints", "hand keypoints"),
    ("/hand/segments", "hand segments"), ("/hand/joints", "hand joints"), ("/object/pose", "object pose"),
    ("/object/articulation", "articulation"),
)


def recording_info(path: str) -> dict:
    """{path, name, exists, frames, fps, channels [str], error} of a recording file.

    Opens the file through ``pointcloud.recording_for`` (kept open and reopened when the file
    changes); a file that cannot be read gives ``error`` instead of raising (the sidebar draws it).
    """
    info = {"path": path, "name": os.path.basename(path), "exists": os.path.isfile(path),
            "frames": None, "fps": None, "channels": [], "error": None}
    if not info["exists"]:
        info["error"] = f"{path} does not exist"
        return info
    try:
        rec = recording_for(path)
        info["frames"] = int(rec.frame_count)
        info["fps"] = float(rec.fps) if rec.fps else None
        counts = dict(rec.channels)
    except Exception as exc:  # a broken file is shown, not raised into the UI
        info["error"] = str(exc)
        return info
    named = []
    for topic, label in CHANNEL_NAMES:
        if counts.get(topic):
            named.append(label)
    extra = sorted(t for t, n in counts.items() if n and t not in dict(CHANNEL_NAMES))
    info["channels"] = named + extra
    return info


def scene_recordings(scene) -> list:
    """Absolute paths of the recordings imported into ``scene`` (``hoi_recording`` of its objects), sorted."""
    paths = {_abspath(o.get(PROP_RECORDING)) for o in scene.objects}
    return sorted(p for p in paths if p)


def hands_with_recording(scene) -> list:
    return [h for h in find_hands(scene) if _abspath(h.get(PROP_RECORDING))]


def tracked_actions(obj) -> list:
    """The Actions ``HOI_<name>_tracked_<n>`` that hoi.track_hand (or hoi.track_object) wrote for ``obj``."""
    base = f"{ACTION_PREFIX}{obj.name}{TRACKED_INFIX}_"
    return sorted((a for a in bpy.data.actions if a.name.startswith(base)), key=lambda a: a.name)


def current_action(obj):
    anim = getattr(obj, "animation_data", None)
    return anim.action if anim is not None else None


# -- models -----------------------------------------------------------------------------------
_header_cache: dict = {}


def model_header(path: str) -> dict | None:
    """The JSON header (name, sources, states, ...) of a .hoimodel, cached by modification time;
    None when it cannot be read. Reads only the header entry of the archive."""
    stamp = _mtime(path)
    if stamp is None:
        return None
    cached = _header_cache.get(path)
    if cached is not None and cached[0] == stamp:
        return cached[1]
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
    except Exception:  # not a model: the synthesis says why when it is pressed
        header = None
    _header_cache[path] = (stamp, header)
    return header


def model_status(obj) -> tuple:
    """(status, text) of ``obj``'s trained model: ('none'|'missing'|'unreadable'|'stale'|'ok', text)."""
    value = obj.get(PROP_MODEL)
    path = _abspath(value)
    if path is None:
        return "none", f"{obj.name}: not trained"
    stamp = _mtime(path)
    if stamp is None:
        return "missing", f"{obj.name}: model {os.path.basename(path)} is missing"
    header = model_header(path)
    if header is None:
        return "unreadable", f"{obj.name}: {os.path.basename(path)} is not a readable model"
    states = len(header.get("states", []))
    digests, folder = header.get("source_digests") or {}, os.path.dirname(path)
    newer = [s for s in header.get("sources", [])
             if _changed_since(source_from_file(str(s), folder), stamp, digests.get(s))]
    if newer:
        return "stale", (f"{obj.name}: model older than {os.path.basename(newer[0])} (stale)")
    return "ok", f"{obj.name}: {os.path.basename(path)}, {states} state{'s' * (states != 1)}"


# names of the training plots (core.animation.plot_training) of a model, its demonstrations' first
TRAINING_PLOTS = (("distance_matrix", "Distance Matrix"), ("column_std", "Column Deviation"),
                  ("object_speed", "Object Speed"), ("hand_states", "PCA Curve"))


def model_pictures(obj) -> list:
    """[Picture] of the training plots of ``obj``'s model that exist beside the model or the .blend
    (or in their ``plots`` folder): per demonstration the distance matrix, column deviation (or
    object speed) and PCA curve, per state the observed poses."""
    path = _abspath(obj.get(PROP_MODEL))
    header = model_header(path) if path else None
    if header is None:
        return []
    folders = [os.path.dirname(path), _blend_dir()]
    names, labels = [], {}
    for source in header.get("sources", []):
        stem = os.path.splitext(os.path.basename(str(source).split(":")[-1]))[0]
        for suffix, label in TRAINING_PLOTS:
            name = f"{stem}_{suffix}.png"
            names.append(name)
            labels[name] = f"{label} ({stem})"
    for s in header.get("states", []):
        name = f"{header.get('name', '')}_state{s.get('index')}_poses.png"
        names.append(name)
        labels[name] = f"State {s.get('name', s.get('index'))} Poses"
    return [Picture(labels[os.path.basename(p)], p) for p in find_pictures(names, folders)]


# -- the synthesis fingerprint ---------------------------------------------------------------
_TRANSFORM_PATHS = ("location", "scale", "delta_location", "delta_scale")
_ROTATION_PATHS = {'QUATERNION': "rotation_quaternion", 'AXIS_ANGLE': "rotation_axis_angle"}


def _curves_of(idblock) -> list:
    """The F-Curves animating ``idblock`` through its Action (its slot's channelbag) and NLA strips."""
    anim = getattr(idblock, "animation_data", None)
    if anim is None:
        return []
    out = []

    def add(action, slot):
        if action is None:
            return
        if hasattr(action, "layers") and len(action.layers):
            for layer in action.layers:
                for strip in layer.strips:
                    if strip.type != 'KEYFRAME':
                        continue
                    bags = [strip.channelbag(slot)] if slot is not None else list(strip.channelbags)
                    for bag in bags:
                        if bag is not None:
                            out.extend(bag.fcurves)
        elif hasattr(action, "fcurves"):
            out.extend(action.fcurves)

    add(anim.action, getattr(anim, "action_slot", None))
    for track in anim.nla_tracks:
        if not track.mute:
            for strip in track.strips:
                add(strip.action, getattr(strip, "action_slot", None))
    return out


def _curve_signature(fc, digest) -> tuple:
    n = len(fc.keyframe_points)
    for prop in ("co", "handle_left", "handle_right"):
        values = np.empty(2 * n, dtype=np.float32)
        fc.keyframe_points.foreach_get(prop, values)
        digest.update(values.tobytes())
    for prop in ("interpolation", "easing", "handle_left_type", "handle_right_type"):
        values = np.empty(n, dtype=np.int32)
        fc.keyframe_points.foreach_get(prop, values)
        digest.update(values.tobytes())
    return (fc.data_path, fc.array_index, n, fc.extrapolation, fc.mute,
            tuple(m.type for m in fc.modifiers if not m.mute))


def _driver_signature(fc) -> tuple:
    driver = fc.driver
    variables = tuple((v.name, v.type, tuple((t.id.name if t.id else "", t.data_path, t.bone_target,
                                               t.transform_type) for t in v.targets))
                      for v in driver.variables)
    return (fc.data_path, fc.array_index, driver.type, driver.expression, variables, fc.mute)


def _static(value):
    """A property value as plain, hashable data."""
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    try:
        return tuple(float(v) for v in value)
    except TypeError:
        return repr(value)


def _object_signature(obj, digest) -> tuple:
    """What of ``obj`` the synthesis reads, without evaluating it: its animation data, the values of
    channels nothing animates, its parenting, constraints, ``hoi_*`` properties and mesh."""
    curves = _curves_of(obj)
    animated = set()
    keyed = []
    for fc in curves:
        animated.add((fc.data_path, fc.array_index))
        keyed.append(_curve_signature(fc, digest))
    anim = obj.animation_data
    drivers = []
    if anim is not None:
        for fc in anim.drivers:
            animated.add((fc.data_path, fc.array_index))
            drivers.append(_driver_signature(fc))
    paths = list(_TRANSFORM_PATHS) + [_ROTATION_PATHS.get(obj.rotation_mode, "rotation_euler")]
    static = []
    for path in paths:
        for i, v in enumerate(getattr(obj, path)):
            if (path, i) not in animated:
                static.append((path, i, float(v)))
    props = []
    for key in sorted(obj.keys()):
        if not key.startswith("hoi_") or key == PROP_INPUTS:
            continue
        path = f'["{key}"]'
        value = None if (path, 0) in animated else _static(obj.get(key))
        props.append((key, value))
    constraints = tuple((c.type, c.name, c.mute, float(c.influence),
                         getattr(getattr(c, "target", None), "name", None)) for c in obj.constraints)
    parent = (obj.parent.name if obj.parent else None, obj.parent_type, obj.parent_bone,
              tuple(float(v) for row in obj.matrix_parent_inverse for v in row))
    mesh = None
    if obj.type == 'MESH' and obj.data is not None:
        coords = np.empty(3 * len(obj.data.vertices), dtype=np.float32)
        obj.data.vertices.foreach_get("co", coords)
        digest.update(coords.tobytes())
        mesh = (len(obj.data.vertices), len(obj.data.polygons),
                tuple((m.type, m.show_render) for m in obj.modifiers))
    return (obj.name, obj.type, obj.rotation_mode, tuple(keyed), tuple(drivers), tuple(static),
            tuple(props), constraints, parent, mesh)


def synthesis_fingerprint(scene, obj, rig) -> str:
    """A hex digest of the inputs of synthesizing ``rig``'s hand for ``obj`` in ``scene``.

    Covers the object, its parents and its descendants (contact empties ``hoi_segment`` /
    ``hoi_contact``, child meshes such as a lid), the model file (path, size, modification
    time), the hand (anatomy, transform) and the scene's frame range and rate. Equal inputs give
    an equal digest in any session; the current frame does not enter.
    """
    digest = hashlib.sha1()
    chain = []
    parent = obj.parent
    while parent is not None:
        chain.append(parent)
        parent = parent.parent
    descendants = sorted((o for o in obj.children_recursive
                          if not is_hoi_hand(o) and not is_hoi_hand(o.parent)), key=lambda o: o.name)
    parts = [_object_signature(o, digest) for o in [obj] + chain + descendants]
    model = _abspath(obj.get(PROP_MODEL))
    try:
        stat = os.stat(model) if model else None
        model_sig = (model, stat.st_size, stat.st_mtime_ns) if stat else (model, None, None)
    except OSError:
        model_sig = (model, None, None)
    hand = (rig.name, str(rig.get(PROP_ANATOMY)), str(rig.get("hoi_hand")),
            tuple(float(v) for row in rig.matrix_world for v in row))
    frames = (int(scene.frame_start), int(scene.frame_end), int(scene.render.fps), float(scene.render.fps_base))
    digest.update(repr((parts, model_sig, hand, frames)).encode())
    return digest.hexdigest()


def synthesis_status(scene, rig) -> tuple:
    """(status, object name or None) of ``rig``'s current Action: NO_SYNTHESIS (not a synthesized
    Action), CURRENT (made from the scene as it is), STALE (its inputs changed since) or PREVIEW
    (the live preview's Action, current)."""
    action = current_action(rig)
    stored = action.get(PROP_INPUTS) if action is not None else None
    if not isinstance(stored, str):
        return NO_SYNTHESIS, None
    name = action.get(PROP_SYNTH_OBJECT)
    obj = scene.objects.get(str(name)) if name else None
    if obj is None:
        return STALE, name
    if synthesis_fingerprint(scene, obj, rig) != stored:
        return STALE, obj.name
    return (PREVIEW if action.get(PROP_PREVIEW) else CURRENT), obj.name


def mark_synthesized(action, obj, fingerprint: str) -> None:
    """Store on a synthesized ``action`` the fingerprint of its inputs and its object."""
    action[PROP_INPUTS] = fingerprint
    action[PROP_SYNTH_OBJECT] = obj.name


# -- the sections -----------------------------------------------------------------------------
def capture_state(context) -> SectionState:
    scene = context.scene
    state = SectionState()
    recordings = scene_recordings(scene)
    for path in recordings:
        info = recording_info(path)
        if info["error"]:
            state.add(f"{info['name']}: {info['error']}", 'ERROR')
            continue
        fps = f" at {info['fps']:.0f} fps" if info["fps"] else ""
        state.add(f"{info['name']}: {info['frames']} frames{fps}", 'FILE_MOVIE')
        state.add("Channels: " + (", ".join(info["channels"]) or "none"), 'DOT')
    hands = find_hands(scene)
    scans = [o for o in scene.objects if o.get("hoi_mesh_source") and not o.get(PROP_RECORDING)]
    state.add(f"Hands: {len(hands)}" + (f" ({', '.join(h.name for h in hands)})" if hands else ""),
              'ARMATURE_DATA')
    if scans:
        state.add(f"Meshes: {', '.join(o.name for o in scans)}", 'MESH_DATA')
    if not recordings and not hands:
        state.hint = "Start: import a recording (.mcap), or add a hand to animate a keyed object"
    elif not hands:
        state.hint = "Add a hand (Add Hand) to animate the object"
    elif hands_with_recording(scene):
        state.hint = "Recording imported: track its hand next (Track)"
    elif find_objects(scene):
        state.hint = "The object has a model: synthesize the hand (Animate)"
    else:
        state.hint = "Key the object and train it (Animate)"
    return state


def track_state(context) -> SectionState:
    scene = context.scene
    state = SectionState()
    hands = hands_with_recording(scene)
    untracked = []
    folders = [_blend_dir()]
    names = []
    for rig in hands:
        tracked = tracked_actions(rig)
        path = _abspath(rig.get(PROP_RECORDING))
        source = os.path.basename(path)
        if tracked:
            state.add(f"{rig.name}: tracked ({tracked[-1].name}, from {source})", 'CHECKMARK')
        else:
            state.add(f"{rig.name}: not tracked ({source})", 'TRACKER')
            untracked.append(rig)
        stem = os.path.splitext(source)[0]
        folders.append(os.path.dirname(path))
        names += [f"{stem}_error.png", f"{stem}_track_error.png", f"{stem}_tracked_error.png"]
    for obj in sorted(scene.objects, key=lambda o: o.name):
        if obj.type == 'MESH' and not is_hoi_hand(obj.parent) and not obj.get(PROP_RECORDING):
            tracked = tracked_actions(obj)
            if tracked:
                state.add(f"{obj.name}: object tracked ({tracked[-1].name})", 'CHECKMARK')
    state.pictures = [Picture("Tracking Error", p) for p in find_pictures(names, folders)]
    if not hands:
        state.hint = "Import a recording first (Capture): tracking needs its hand rig"
    elif untracked:
        active = context.active_object
        if active in untracked:
            state.hint = f"Press Track Hand to track {active.name}"
        else:
            state.hint = f"Select {untracked[0].name} and press Track Hand"
    else:
        state.hint = "Tracked: train the object from the tracked recording (Animate)"
    return state


def prior_state(context) -> SectionState:
    scene = context.scene
    state = SectionState()
    priors = []
    for obj in sorted(scene.objects, key=lambda o: o.name):
        path = _abspath(obj.get(PROP_PRIOR))
        if path:
            priors.append((obj, path))
    folders, names = [_blend_dir()], []
    for obj, path in priors:
        exists = os.path.isfile(path)
        state.add(f"{obj.name}: prior {os.path.basename(path)}" + ("" if exists else " (missing)"),
                  'CHECKMARK' if exists else 'ERROR')
        stem = os.path.splitext(os.path.basename(path))[0]
        folders.append(os.path.dirname(path))
        names += [f"{stem}_density.png", f"{stem}_prior_density.png"]
    # the correspondence Empties Synthesize Grasp warps with (shared/spec/grasp.md)
    for obj in sorted(scene.objects, key=lambda o: o.name):
        if obj.type == 'MESH':
            count = sum(1 for c in obj.children if c.type == 'EMPTY' and PROP_PAIR in c.keys())
            if count:
                state.add(f"{obj.name}: {count} correspondence Empties ({PROP_PAIR})", 'EMPTY_DATA')
    stem = _blend_stem()
    if stem:
        names += [f"{stem}_density.png", f"{stem}_prior_density.png"]
    state.pictures = [Picture("Prior Density", p) for p in find_pictures(names, folders)]
    grasps = []
    for rig in find_hands(scene):
        action = current_action(rig)
        if action is not None and action.get(PROP_GRASP_METRICS) is not None:
            grasps.append(rig)
            state.add(f"{rig.name}: grasp synthesized ({action.name})", 'CHECKMARK')
    if grasps:
        state.hint = "Grasp placed: export the hand (Export) or refine it by hand"
    elif not priors:
        state.hint = ("Build a grasp prior from a tracked recording (Build Prior), then synthesize a grasp"
                      if hands_with_recording(scene) else
                      "Optional: a grasp prior comes from tracked recordings (Capture, Track)")
    else:
        state.hint = "Select the target object and press Synthesize Grasp"
    return state


def animate_state(context) -> SectionState:
    scene = context.scene
    state = SectionState()
    objects = find_objects(scene)
    statuses = []
    for obj in objects:
        status, text = model_status(obj)
        statuses.append((obj, status))
        icon = {"ok": 'CHECKMARK', "stale": 'ERROR', "missing": 'ERROR', "unreadable": 'ERROR'}.get(status, 'DOT')
        state.add(text, icon)
        state.pictures += model_pictures(obj)
    hands = find_hands(scene)
    synthesized = []
    for rig in hands:
        status, name = synthesis_status(scene, rig)
        action = current_action(rig)
        if status == STALE:
            state.add(f"{rig.name}: {action.name} is stale (the object changed)", 'ERROR')
        elif status in (CURRENT, PREVIEW):
            what = "live preview" if status == PREVIEW else "synthesized"
            state.add(f"{rig.name}: {what} ({action.name})", 'CHECKMARK')
        synthesized.append(status)
    stem = _blend_stem()
    if stem:
        folders = [_blend_dir(), os.path.join(_blend_dir(), "metrics")]
        found = find_pictures([f"{stem}_metrics.png", f"{stem}_contact_sheet.png"], folders)
        state.pictures += [Picture("Shot Metrics" if p.endswith("_metrics.png") else "Contact Sheet", p)
                           for p in found]
    try:
        pairing = find_pairing(scene, getattr(context, "active_object", None)) if hands and objects else None
    except Exception as exc:  # the synthesis's own refusal: shown as the hint
        pairing, problem = None, str(exc)
    else:
        problem = None
    bad = [(o, s) for o, s in statuses if s in ("missing", "unreadable", "stale")]
    if not objects:
        state.add("No object with a trained model (hoi_model)", 'INFO')
        state.hint = "Select the object and press Train Object with its tracked recording"
    elif bad:
        obj, status = bad[0]
        state.hint = (f"Train {obj.name} again: its model is older than its recording" if status == "stale"
                      else f"Train {obj.name} again or fix its hoi_model path")
    elif not hands:
        state.hint = "Add a hand (Capture) to synthesize"
    elif problem:
        state.hint = problem
    elif STALE in synthesized:
        state.hint = "The object changed since the synthesis: press Synthesize Hand again"
    elif CURRENT in synthesized:
        state.hint = "Synthesized: export the hand (Export)"
    elif PREVIEW in synthesized:
        state.hint = "Live preview shown: press Synthesize Hand for the final animation"
    else:
        state.hint = f"Key {pairing[1].name if pairing else 'the object'}, then press Synthesize Hand"
    return state


def export_state(context) -> SectionState:
    scene = context.scene
    state = SectionState()
    hands = find_hands(scene)
    animated = [h for h in hands if current_action(h) is not None]
    for rig in hands:
        action = current_action(rig)
        state.add(f"{rig.name}: {action.name if action else 'no animation'}", 'ACTION' if action else 'DOT')
    settings = getattr(scene, "hoi", None)
    preset = getattr(settings, "naming_preset", "RIGIFY").capitalize()
    if not hands:
        state.hint = "Nothing to export: add a hand first (Capture)"
    elif not animated:
        state.hint = "The hand has no animation yet: track or synthesize it first"
    else:
        state.hint = f"Export the hand to FBX with {preset} bone names"
    return state


__all__ = ["SectionState", "Picture", "recording_info", "scene_recordings", "tracked_actions", "model_status",
           "model_pictures", "synthesis_fingerprint", "synthesis_status", "mark_synthesized", "capture_state",
           "track_state", "prior_state", "animate_state", "export_state", "find_pictures",
           "PROP_INPUTS", "PROP_SYNTH_OBJECT", "PROP_PREVIEW", "NO_SYNTHESIS", "CURRENT", "STALE", "PREVIEW",
           "ARTICULATION_PREFIX", "PROP_CONTACT", "PROP_SEGMENT"]
