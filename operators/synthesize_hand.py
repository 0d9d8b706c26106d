"""Synthesize Hand (``hoi.synthesize_hand``): the hand's animation from the keyed object (thesis 6.3.3).

Thin: the pairing and the object's animation come from
``hoi_addon.scene_input`` (``shared/spec/scene.md``: ``hoi_model``, the keyed
pose, ``hoi_articulation_<name>``, contact Empties), over the scene's frame
range; the trained model is ``core.animation.TrainedObject.load``; the job is
``core.synthesis.iter_synthesize_hand`` with the rig's own anatomy. The palm
(world) is mapped into the rig's armature space by the inverse of the rig
object's world matrix (at the current frame) and keyed with the joint angles
as a NEW Action ``HOI_<object>_<n>`` (the first free n) on the hand, one key
per frame; the previous Action keeps a fake user. The Action carries
``hoi_synthesis_inputs``, the fingerprint of its inputs (``hoi_addon.scene_state``; the sidebar
calls the Action stale when they change). ``avoid_intersections`` (on by default)
runs core.intersection over the shot; off, the synthesis is the thesis's alone (a preview).
``write_metrics`` (on by default) measures the new Action (hoi_addon.step_pictures) and writes
``<blend>_metrics.json`` / ``.png`` beside a saved .blend.

From a button the job runs modally (progress bar, Esc cancels and leaves the
scene unchanged); in ``blender --background`` and from scripts it runs
synchronously. Errors are reported and change nothing.
"""

import bpy
import numpy as np
from bpy.props import BoolProperty

from ..core.errors import SceneError
from ..core.kinematics import HandPose
from ..hoi_addon.actions import ACTION_PREFIX, free_action_name, write_pose_action
from ..hoi_addon.rig import anatomy_of, find_hands, is_hoi_hand
from ..hoi_addon.runner import ModalJobMixin
from ..hoi_addon.scene_input import check_model_fits, find_objects, find_pairing, read_object_animation
from ..hoi_addon.step_pictures import report_pictures, write_shot_metrics
from ..hoi_addon.scene_state import PROP_INPUTS, PROP_SYNTH_OBJECT, synthesis_fingerprint


class HOI_OT_synthesize_hand(ModalJobMixin, bpy.types.Operator):
    """Synthesize the hand's animation from the keyed object (its pose, articulation and contact empties) as a new Action on the hand"""

    bl_idname = "hoi.synthesize_hand"
    bl_label = "Synthesize Hand"
    bl_options = {'REGISTER', 'UNDO'}

    job_name = "HOI synthesize"

    avoid_intersections: BoolProperty(
        name="Avoid Intersections", default=True,
        description="Keep the hand out of the object on every frame (core.intersection; a few seconds a shot). "
                    "Off: the thesis's synthesis alone, under a second, for a quick preview")
    write_metrics: BoolProperty(
        name="Write Metrics", default=True,
        description="Measure the new Action on every frame (penetration, contact distances, joint steps) and "
                    "write <blend>_metrics.json and .png beside the saved .blend (shown in the sidebar)")

    _rig_name = None
    _obj_name = None
    _frame_start = 1
    _warnings = None
    _inputs = None

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            cls.poll_message_set("no scene")
            return False
        if context.mode not in {'OBJECT', 'POSE'}:
            cls.poll_message_set("switch to Object or Pose Mode to synthesize the hand")
            return False
        if not find_hands(context.scene):
            cls.poll_message_set("the scene has no HOI hand: add one with Add > HOI Hand")
            return False
        if not find_objects(context.scene):
            cls.poll_message_set("no object has a 'hoi_model' custom property (its trained model)")
            return False
        return True

    def make_job(self, context):
        from ..core.animation import TrainedObject
        from ..core.synthesis import iter_synthesize_hand

        scene = context.scene
        rig, obj = find_pairing(scene, getattr(context, "active_object", None))
        anatomy = anatomy_of(rig)
        self._warnings = []
        animation, path = read_object_animation(scene, obj, scene.frame_start, scene.frame_end,
                                                warnings=self._warnings)
        model = TrainedObject.load(path)
        missing = [n for n in getattr(model, "articulation_names", []) if n not in animation.articulation]
        if missing:
            props = ", ".join(f"'hoi_articulation_{n}'" for n in missing)
            raise SceneError(f"object {obj.name!r} has no custom property {props}: its model {model.name!r} was "
                             f"trained with the articulation {', '.join(missing)}; add the property and key it "
                             f"over frames {scene.frame_start}-{scene.frame_end}")
        check_model_fits(obj, model, animation)
        self._rig_name, self._obj_name = rig.name, obj.name
        # what the sidebar and the live preview compare against to call the Action stale
        self._inputs = synthesis_fingerprint(scene, obj, rig)
        self._frame_start = int(scene.frame_start)
        from ..core.synthesis import SynthesisSettings

        job = iter_synthesize_hand(model, animation, anatomy,
                                   SynthesisSettings(avoid_penetration=bool(getattr(self, "avoid_intersections", True))))
        measure = getattr(self, "write_metrics", True) and bool(bpy.data.filepath) and bool(animation.parts)
        return _measured(job, anatomy, animation) if measure else _measured(job)

    def finish(self, context, measured):
        result, metrics = measured
        rig = bpy.data.objects.get(self._rig_name) if self._rig_name else None
        if rig is None or not is_hoi_hand(rig):
            raise SceneError(f"hand {self._rig_name!r} is gone; the synthesized motion was not written")
        for warning in self._warnings or ():
            self.report({'WARNING'}, warning)
        armature_from_world = np.linalg.inv(np.array(rig.matrix_world, dtype=float))
        palm = armature_from_world @ result.palm
        anim = rig.animation_data
        previous = anim.action.name if anim is not None and anim.action is not None else None
        action = write_pose_action(rig, HandPose(palm, result.angles), frame_start=self._frame_start,
                                   name=free_action_name(f"{ACTION_PREFIX}{self._obj_name}"))
        if self._inputs:
            action[PROP_INPUTS], action[PROP_SYNTH_OBJECT] = self._inputs, self._obj_name
        count = len(result.palm)
        kept = f"; the previous action {previous!r} is kept" if previous else ""
        self.report({'INFO'}, f"Synthesized {count} frame{'s' * (count != 1)} of {rig.name!r} for "
                              f"{self._obj_name!r}: new action {action.name!r}, frames {self._frame_start}-"
                              f"{self._frame_start + count - 1}{kept}")
        if metrics is not None:
            report_pictures(self, "Shot metrics", write_shot_metrics, metrics, self._frame_start, action.name)
        return {'FINISHED'}

    def cleanup(self, context):
        self._warnings = None


def _measured(job, anatomy=None, animation=None):
    """The synthesis job, then (with an anatomy and the animation) its metrics on every frame: a job
    returning (HandAnimation, ShotMetrics or None)."""
    from ..core.shotmetrics import iter_shot_metrics

    result = yield from job
    if anatomy is None:
        return result, None
    metrics = yield from iter_shot_metrics(anatomy, result.palm_object, result.angles, animation.parts,
                                           animation.contacts)
    return result, metrics


register, unregister = bpy.utils.register_classes_factory((HOI_OT_synthesize_hand,))
