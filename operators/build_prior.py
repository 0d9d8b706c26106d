"""Build Prior (``hoi.build_prior``): the object-dependent hand pose prior of the active object from
the scene's demonstration (thesis 5.2-5.3, ``core.prior``; what ``hoi prior build`` makes from
recordings).

The demonstration is in the scene: a HOI hand with an Action (tracked with Track Hand, or the
hand of an imported recording) and the active object's animation on the same frames (tracked
with Track Object, or keyed); see ``hoi_addon.grasping``. The firmly held frames are found by
the velocity criterion of thesis figure 5.8 unless All Frames is on. The prior is written
atomically (``HandPrior.save``) to ``filepath`` or, by default, to the first free
``//priors/<object>.npz`` beside the saved .blend (never into the add-on's folder), and its path
is stored on the object as ``hoi_prior``, which is the only scene change (undo removes it; the
file stays). A job with progress (console in the background; progress bar and Esc in the UI,
where Esc writes nothing).
"""

import os

import bpy
from bpy.props import BoolProperty, FloatProperty, IntProperty, StringProperty

from ..core.errors import SceneError
from ..hoi_addon.grasping import (
    PROP_PRIOR, build_prior_job, build_prior_problem, make_folder, prior_hand, prior_output_path,
    read_demonstration, stored_path,
)
from ..hoi_addon.object_tracking import object_mesh
from ..hoi_addon.rig import anatomy_of
from ..hoi_addon.preferences import apply_thread_preference
from ..hoi_addon.runner import DialogJobMixin
from ..hoi_addon.step_pictures import report_pictures, write_prior_density
from .polls import mode_and_problem


class HOI_OT_build_prior(DialogJobMixin, bpy.types.Operator):
    """Build the active object's hand pose prior from the scene's tracked hand and object (the firmly held frames), save it beside the .blend and set the object's 'hoi_prior'"""

    bl_idname = "hoi.build_prior"
    bl_label = "Build Prior"
    bl_options = {'REGISTER', 'UNDO'}

    job_name = "HOI prior"
    dialog_confirm = "Build"

    filepath: StringProperty(
        name="Prior File", subtype='FILE_PATH', default="",
        description="Where to write the prior (.npz); empty: //priors/<object>.npz beside the saved .blend "
                    "(the first free name)")
    hand: StringProperty(
        name="Hand", default="",
        description="The HOI hand that held the object; empty: the scene's only animated hand")
    frame_start: IntProperty(name="Start", default=-1, min=-1,
                             description="First scene frame of the demonstration; -1: the hand's first key")
    frame_end: IntProperty(name="End", default=-1, min=-1,
                           description="Last scene frame of the demonstration; -1: the hand's last key")
    all_frames: BoolProperty(
        name="All Frames", default=False,
        description="Use every frame from Start to End instead of the firmly held ones (thesis figure 5.8)")
    contact_threshold: FloatProperty(
        name="Contact Distance", default=3.0, min=0.1, soft_max=10.0, unit='NONE', precision=1,
        description="Distance in millimetres from a segment's surface within which an object point is a contact")
    sigma_factor: FloatProperty(
        name="Kernel Factor", default=10.0, min=0.1, soft_max=20.0,
        description="Factor on the samples' maximum nearest-neighbour distance giving the kernel width "
                    "(the thesis uses 10)")

    _obj_name = None
    _path = None
    _make_folder = None
    _hand_name = None
    _first_frame = 0

    @classmethod
    def poll(cls, context):
        return mode_and_problem(cls, context, "switch to Object Mode to build a prior", build_prior_problem)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "filepath")
        layout.prop_search(self, "hand", context.scene, "objects")
        col = layout.column(align=True)
        col.prop(self, "frame_start", text="Frames Start")
        col.prop(self, "frame_end", text="End")
        layout.prop(self, "all_frames")
        layout.prop(self, "contact_threshold")
        layout.prop(self, "sigma_factor")

    def make_job(self, context):
        obj = context.active_object
        problem = build_prior_problem(context)
        if problem is not None:
            raise SceneError(problem)
        rig = prior_hand(context.scene, obj, self.hand)
        self._path, self._make_folder = prior_output_path(obj, self.filepath)
        mesh = object_mesh(obj)
        frames, segments, poses = read_demonstration(context.scene, rig, obj, self.frame_start, self.frame_end)
        render = context.scene.render
        apply_thread_preference(context)
        self._obj_name, self._hand_name, self._first_frame = obj.name, rig.name, int(frames[0])
        return build_prior_job(f"{rig.name} holding {obj.name}", anatomy_of(rig), segments, poses,
                               render.fps / render.fps_base, mesh,
                               frames=(0, len(frames)) if self.all_frames else None,
                               sigma_factor=float(self.sigma_factor),
                               contact_threshold=float(self.contact_threshold) / 1000.0)

    def finish(self, context, result):
        prior, sequence = result
        obj = bpy.data.objects.get(self._obj_name) if self._obj_name else None
        if obj is None:
            raise SceneError(f"object {self._obj_name!r} is gone; the prior was not written")
        make_folder(self._make_folder)
        replaced = os.path.exists(self._path)
        prior.save(self._path)
        stored = stored_path(self._path)
        obj[PROP_PRIOR] = stored
        from ..core.handmodel import N_SEGMENTS, SEGMENT_NAMES
        touched = [SEGMENT_NAMES[s] for s in range(N_SEGMENTS) if len(sequence.contacts[s])]
        first, last = (self._first_frame + int(f) for f in (sequence.frames.min(), sequence.frames.max()))
        self.report({'INFO'}, f"Prior of {obj.name!r} from {self._hand_name!r}: {len(prior.samples)} held frames "
                              f"(scene frames {first}-{last}), "
                              f"contacts on {', '.join(touched) or 'no segment'}, kernel widths "
                              f"{1e3 * prior.sigma.min():.1f}-{1e3 * prior.sigma.max():.1f} mm -> {stored!r}"
                              f"{' (replaced)' if replaced else ''}, set as its {PROP_PRIOR!r}")
        report_pictures(self, "Prior density", write_prior_density, prior, self._path)
        return {'FINISHED'}

    def cleanup(self, context):
        self._make_folder = None


register, unregister = bpy.utils.register_classes_factory((HOI_OT_build_prior,))
