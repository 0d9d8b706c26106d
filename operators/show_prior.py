"""Show Prior Samples (``hoi.show_prior``): the active object's hand pose prior as its observed
segment poses around the object, coloured by density, red low and green high (thesis figure
5.12; ``hoi_addon.prior_view``).

The prior is Prior (``prior_path``) or the object's ``hoi_prior`` (Build Prior sets it). The
points are a child of the object named "<object> Prior Samples"; showing again refills that
cloud. When the object's mesh is not the prior's own (another cup), the samples sit where they
would on the prior's object, and a warning says so (the grasp warps them; this view does not).
Undoable; a missing or unreadable prior is refused and changes nothing.
"""

import bpy
import numpy as np
from bpy.props import StringProperty

from ..core.errors import HoiError
from ..hoi_addon.grasping import prior_path_of
from ..hoi_addon.prior_view import show_prior_problem, show_prior_samples
from .polls import mode_and_problem


class HOI_OT_show_prior(bpy.types.Operator):
    """Show the active object's hand pose prior: every observed segment pose as a point around the object, coloured by its density under the prior (red low, green high; Material Preview shows the colours)"""

    bl_idname = "hoi.show_prior"
    bl_label = "Show Prior Samples"
    bl_options = {'REGISTER', 'UNDO'}

    prior_path: StringProperty(
        name="Prior", subtype='FILE_PATH', default="",
        description="The prior (.npz, Build Prior or hoi prior build); empty: the object's 'hoi_prior'")

    @classmethod
    def poll(cls, context):
        return mode_and_problem(cls, context, "switch to Object Mode to show a prior", show_prior_problem)

    def execute(self, context):
        obj = context.active_object
        try:
            shown = show_prior_samples(obj, prior_path_of(obj, self.prior_path))
        except HoiError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"{shown['prior']}: {shown['samples']} poses x {shown['segments']} segments as "
                              f"{shown['cloud'].name!r}, red low to green high density, each segment over its own "
                              f"range (at most a factor {np.exp(shown['span']):.3g}; Material Preview shows the "
                              "colours)")
        if not shown["own_mesh"]:
            self.report({'WARNING'}, f"{obj.name!r} is not the prior's own object: its samples are shown where "
                                     "they lie on the prior's object (Synthesize Grasp warps them onto this one)")
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_show_prior,))
