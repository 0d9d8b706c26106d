"""Add Pair (``hoi.add_pair``): one correspondence pair for Synthesize Grasp's warp, as the
artist sets it in the scene (shared/spec/grasp.md: two Empties with the same ``hoi_pair`` label,
one parented to the prior's object and one to the object to grasp; ``hoi_addon.grasping``).

With the two meshes selected it adds an Empty to each, at its surface point nearest the 3D
cursor, labelled "pair N" (the first N free on both) or the given label; the artist then moves
each Empty onto the matching feature (handle top, rim, bottom). Synthesize Grasp reads the pairs
when no correspondence file is given. Undoable; a taken label is refused and changes nothing.
"""

import bpy
from bpy.props import StringProperty

from ..core.errors import SceneError
from ..hoi_addon.grasping import add_pair_empties, pair_problem
from .polls import mode_and_problem


class HOI_OT_add_pair(bpy.types.Operator):
    """Add a correspondence pair for Synthesize Grasp: an Empty on each of the two selected meshes at the 3D cursor, both with one 'hoi_pair' label; move each onto the matching point"""

    bl_idname = "hoi.add_pair"
    bl_label = "Add Pair"
    bl_options = {'REGISTER', 'UNDO'}

    label: StringProperty(name="Label", default="",
                          description="The pair's name ('hoi_pair'); empty: the first free 'pair N'")

    @classmethod
    def poll(cls, context):
        return mode_and_problem(cls, context, "switch to Object Mode to add a pair", pair_problem)

    def execute(self, context):
        try:
            label, empties = add_pair_empties(context, self.label)
        except SceneError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Pair {label!r}: Empties {empties[0].name!r} and {empties[1].name!r} at the 3D "
                              "cursor; move each onto the matching point of its mesh")
        return {'FINISHED'}


register, unregister = bpy.utils.register_classes_factory((HOI_OT_add_pair,))
