"""Live preview (issue #7): the hand re-synthesizes on the next frame change after the artist edits
the object, when ``scene.hoi.live_preview`` is on (the sidebar's Animate section).

A ``frame_change_post`` handler (persistent, added by ``register``, removed by ``unregister``)
compares :func:`scene_state.synthesis_fingerprint` of the scene's hand/object pairing
(``scene_input.find_pairing``) with the fingerprint stored on the hand's Action. When they differ
it runs the synthesis of thesis 6.3.3 without the intersection avoidance
(``SynthesisSettings(avoid_penetration=False)``: #6's fast path; a key edit re-synthesizes from
the cached keys of one ``core.synthesis.Synthesizer`` kept per pairing) and writes the result
into the hand's preview Action ``HOI_<object>_preview``, marked ``hoi_live_preview``: the
preview replaces its own previous Action each time (there is only ever one preview Action per
hand) and never touches the artist's Actions; the artist's Action that was on the hand keeps a
fake user. A final animation (with the intersection avoidance) is what Synthesize Hand writes.

Guards: the handler does nothing while it runs (the scene reader changes frames, which calls
the handler again), while a render job runs, or when the scene has no pairing. A failure
(the model cannot be read, the pairing is ambiguous, ...) is printed once to the console, kept
in ``scene.hoi.live_preview_status`` (the sidebar shows it) and turns the live preview off;
nothing is raised into Blender's frame change.
"""

from __future__ import annotations

import contextlib
import os
import time

import bpy
import numpy as np

from ..core.errors import HoiError, SceneError
from .actions import ACTION_PREFIX, write_pose_action
from .pointcloud import suspended
from .registration import add_handlers, remove_handlers
from .rig import anatomy_of, find_hands
from .scene_input import check_model_fits, find_objects, find_pairing, read_object_animation
from .scene_state import PROP_INPUTS, PROP_PREVIEW, PROP_SYNTH_OBJECT, current_action, synthesis_fingerprint

PREVIEW_SUFFIX = "_preview"

#: outcomes of :func:`update_preview`
NOTHING, UNCHANGED, SYNTHESIZED = "nothing to preview", "unchanged", "synthesized"

_running = False
#: (rig name, object name) -> (model path, model mtime_ns, anatomy json, Synthesizer): its key cache
_synthesizers: dict = {}


def preview_name(obj) -> str:
    return f"{ACTION_PREFIX}{obj.name}{PREVIEW_SUFFIX}"


def preview_action(rig):
    """The live preview's Action of ``rig`` (marked ``hoi_live_preview`` = the rig's name), or None."""
    for action in bpy.data.actions:
        if action.get(PROP_PREVIEW) == rig.name:
            return action
    return None


def _synthesizer(rig, obj, path, anatomy):
    from ..core.animation import TrainedObject
    from ..core.synthesis import SynthesisSettings, Synthesizer

    stamp = os.stat(path).st_mtime_ns
    key = (rig.name, obj.name)
    cached = _synthesizers.get(key)
    signature = (path, stamp, str(rig.get("hoi_anatomy")))
    if cached is not None and cached[0] == signature:
        return cached[1], cached[2]
    model = TrainedObject.load(path)
    synth = Synthesizer(model, anatomy, SynthesisSettings(avoid_penetration=False))
    _synthesizers[key] = (signature, model, synth)
    return model, synth


@contextlib.contextmanager
def _hand_still(rig):
    """The rig's Action taken off while the scene reader steps through the frames, put back after:
    the hand does not enter the object's motion, and a still hand spares re-skinning its mesh on
    every frame (most of the reader's time with an animated hand)."""
    anim = rig.animation_data
    action = anim.action if anim is not None else None
    if action is None:
        yield
        return
    slot = getattr(anim, "action_slot", None)
    anim.action = None
    try:
        yield
    finally:
        anim.action = action
        if slot is not None:
            anim.action_slot = slot


def _synthesize(scene, rig, obj):
    """(HandPose in the rig's armature space (F frames), first frame) synthesized for ``obj``."""
    from ..core.jobs import run
    from ..core.kinematics import HandPose

    anatomy = anatomy_of(rig)
    with _hand_still(rig):
        animation, path = read_object_animation(scene, obj, scene.frame_start, scene.frame_end)
    model, synth = _synthesizer(rig, obj, path, anatomy)
    missing = [n for n in getattr(model, "articulation_names", []) if n not in animation.articulation]
    if missing:
        raise SceneError(f"object {obj.name!r} has no custom property "
                         f"{', '.join(repr('hoi_articulation_' + n) for n in missing)} that its model needs")
    check_model_fits(obj, model, animation)
    result = run(synth.iter_synthesize(animation))
    palm = np.linalg.inv(np.array(rig.matrix_world, dtype=float)) @ result.palm
    return HandPose(palm, result.angles), int(scene.frame_start)


def update_preview(scene, active=None) -> str:
    """Re-synthesize the preview of ``scene``'s pairing when its inputs changed; return NOTHING,
    UNCHANGED or SYNTHESIZED. Raises the project's errors (the handler catches them)."""
    if not find_hands(scene) or not find_objects(scene):
        return NOTHING
    rig, obj = find_pairing(scene, active)
    fingerprint = synthesis_fingerprint(scene, obj, rig)
    action = current_action(rig)
    if action is not None and action.get(PROP_INPUTS) == fingerprint:
        return UNCHANGED
    old = preview_action(rig)
    if old is not None and old.get(PROP_INPUTS) == fingerprint:
        # the preview is up to date but another Action was put on the hand: show the preview again
        rig.animation_data.action = old
        slots = getattr(old, "slots", None)
        if slots is not None and len(slots):
            rig.animation_data.action_slot = slots[0]
        return UNCHANGED
    pose, first = _synthesize(scene, rig, obj)
    new = write_pose_action(rig, pose, frame_start=first, name=f"{preview_name(obj)}.new")
    new[PROP_INPUTS], new[PROP_SYNTH_OBJECT], new[PROP_PREVIEW] = fingerprint, obj.name, rig.name
    if old is not None:
        bpy.data.actions.remove(old)  # the preview's own Action only: no pile of previews
    new.name = preview_name(obj)
    return SYNTHESIZED


def _rendering() -> bool:
    try:
        return bpy.app.is_job_running('RENDER')
    except (AttributeError, TypeError):
        return False


def _stop(settings, message: str) -> None:
    print(message, flush=True)
    try:
        settings.live_preview = False  # first: its update clears the status
        settings.live_preview_status = message[:1000]
    except (AttributeError, TypeError):
        pass


@bpy.app.handlers.persistent
def on_frame_change(scene, depsgraph=None):
    global _running
    settings = getattr(scene, "hoi", None)
    if _running or settings is None or not getattr(settings, "live_preview", False) or _rendering():
        return
    _running = True
    try:
        start = time.perf_counter()
        with suspended():  # the reader's frame changes must not refill point clouds
            outcome = update_preview(scene, getattr(bpy.context, "active_object", None))
        if outcome == SYNTHESIZED:
            settings.live_preview_status = (f"re-synthesized on frame {scene.frame_current} in "
                                            f"{time.perf_counter() - start:.2f} s")
        elif outcome == NOTHING:
            settings.live_preview_status = "nothing to preview: no hand and object with a model"
    except Exception as exc:  # never raise into Blender's frame change: report once, turn off
        what = "" if isinstance(exc, HoiError) else f"{type(exc).__name__}: "
        _stop(settings, f"HOI live preview turned off: {what}{exc}")
    finally:
        _running = False


@bpy.app.handlers.persistent
def on_load_pre(*_args):
    _synthesizers.clear()


def _handlers():
    return ((bpy.app.handlers.frame_change_post, on_frame_change), (bpy.app.handlers.load_pre, on_load_pre))


def register():
    add_handlers(_handlers())


def unregister():
    remove_handlers(_handlers())
    _synthesizers.clear()
