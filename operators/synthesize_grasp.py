"""Synthesize Grasp (``hoi.synthesize_grasp``): one grasp of the active object from a hand pose prior
(thesis 5.4-5.5: the prior retargeted to the hand and warped onto the object, belief propagation
over the hand's segments; ``core.grasp``, what ``hoi grasp`` runs).

The active object is the target mesh (closed, metres, its object frame). The prior is the
object's ``hoi_prior`` (set by Build Prior) or a chosen file. When the object is the prior's own
mesh no correspondences are needed; another object needs correspondences from the prior's mesh
to this one (shared/spec/grasp.md): a correspondence file, or pairs of Empties with the same
``hoi_pair`` label, one parented to the prior's object and one to this one (the file wins). The hand is the selected HOI hand, or a
new one of the prior's hand (its first demonstration's anatomy) placed at the object and paired
with it (``hoi_object``). The grasp is keyed as a NEW Action ``HOI_<object>_grasp_<n>`` with one
key on the current frame, the hand placed relative to the object's current pose; the previous
Action keeps a fake user. The grasp's metrics (penetration, contact distances of the segments
that touched in the prior, anatomical violation) are reported and kept on the Action as JSON
(``hoi_grasp_metrics``). A job with progress; Esc changes nothing.
"""

import bpy
from bpy.props import IntProperty, StringProperty

from ..core.errors import SceneError
from ..hoi_addon.grasping import (empty_correspondences, grasp_hand, grasp_job, grasp_problem, metrics_text,
                                  place_grasp, prior_path_of)
from ..hoi_addon.object_tracking import object_mesh
from ..hoi_addon.rig import anatomy_of
from ..hoi_addon.preferences import apply_thread_preference
from ..hoi_addon.runner import DialogJobMixin
from .polls import mode_and_problem


class HOI_OT_synthesize_grasp(DialogJobMixin, bpy.types.Operator):
    """Synthesize a grasp of the active object from its hand pose prior and key it on the selected HOI hand (or a new one) as a new Action on the current frame"""

    bl_idname = "hoi.synthesize_grasp"
    bl_label = "Synthesize Grasp"
    bl_options = {'REGISTER', 'UNDO'}

    job_name = "HOI grasp"
    dialog_confirm = "Grasp"

    prior_path: StringProperty(
        name="Prior", subtype='FILE_PATH', default="",
        description="The prior (.npz, Build Prior or hoi prior build); empty: the object's 'hoi_prior'")
    correspondences: StringProperty(
        name="Correspondences", subtype='FILE_PATH', default="",
        description="Point pairs from the prior's object to this one (JSON, hoi.correspondences); empty: the "
                    "pair Empties ('hoi_pair' labels) on both objects, or none when the object is the prior's own")
    seed: IntProperty(name="Seed", default=0, min=0, description="Seed of the local sampling (same seed, same grasp)")
    samples: IntProperty(name="Samples", default=64, min=1, soft_max=256,
                         description="Pose samples per segment and round (more: slower, closer)")
    levels: IntProperty(name="Rounds", default=10, min=0, soft_max=20,
                        description="Rounds of local sampling and belief propagation")

    _obj_name = None
    _rig_name = None
    _frame = 1

    @classmethod
    def poll(cls, context):
        return mode_and_problem(cls, context, "switch to Object Mode to synthesize a grasp", grasp_problem)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "prior_path")
        layout.prop(self, "correspondences")
        layout.prop(self, "seed")
        col = layout.column(align=True)
        col.prop(self, "samples")
        col.prop(self, "levels")

    def make_job(self, context):
        from ..core.grasp import GraspSettings

        obj = context.active_object
        problem = grasp_problem(context)
        if problem is not None:
            raise SceneError(problem)
        prior = prior_path_of(obj, self.prior_path)
        rig = grasp_hand(context, obj)
        anatomy = anatomy_of(rig) if rig is not None else None
        settings = GraspSettings(seed=int(self.seed), samples=int(self.samples), levels=int(self.levels),
                                 keep=min(GraspSettings.keep, int(self.samples)))
        pairs = bpy.path.abspath(self.correspondences) if self.correspondences else None
        # without a file, the pair Empties on the object and on the prior's (shared/spec/grasp.md)
        empties = None if pairs else empty_correspondences(context.scene, obj)
        self._obj_name = obj.name
        self._rig_name = rig.name if rig is not None else None
        self._frame = context.scene.frame_current
        apply_thread_preference(context)
        if empties is not None:
            corr, source = empties
            return grasp_job(prior, object_mesh(obj), f"mesh {obj.name!r}", None, anatomy, settings, pairs=corr,
                             pairs_source=(source.name, object_mesh(source)[0]))
        return grasp_job(prior, object_mesh(obj), f"mesh {obj.name!r}", pairs, anatomy, settings)

    def finish(self, context, result):
        grasp, anatomy, warp_report = result
        obj = bpy.data.objects.get(self._obj_name) if self._obj_name else None
        if obj is None:
            raise SceneError(f"object {self._obj_name!r} is gone; the grasp was not applied")
        rig = None
        if self._rig_name is not None:
            rig = bpy.data.objects.get(self._rig_name)
            if rig is None:
                raise SceneError(f"hand {self._rig_name!r} is gone; the grasp was not applied")
        previous = rig.animation_data.action.name if rig is not None and rig.animation_data \
            and rig.animation_data.action else None
        rig, action, new = place_grasp(context, obj, rig, anatomy, grasp, self._frame)
        for o in context.view_layer.objects:
            o.select_set(False)
        rig.select_set(True)
        context.view_layer.objects.active = rig
        which = f"new hand {rig.name!r}" if new else f"hand {rig.name!r}"
        kept = f"; the previous action {previous!r} is kept" if previous else ""
        warped = ""
        if warp_report is not None and "pair_residual_mm" in warp_report:
            import numpy as np
            warped = f"; warp residual {float(np.max(warp_report['pair_residual_mm'])):.1f} mm"
        self.report({'INFO'}, f"Grasp of {obj.name!r} on {which}, frame {self._frame}, action {action.name!r} "
                              f"({grasp.seconds:.1f} s): {metrics_text(grasp.metrics)}{warped}{kept}")
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_synthesize_grasp,))
