"""Small scene builders shared by the Blender tests (the bpy module)."""

import bpy


def camera_object(name="Camera Body"):
    """The camera of core.objects as a mesh object linked to the scene (rest articulation)."""
    from hoi_animator.core.objects import make_object

    verts, faces, _ = make_object("camera").mesh()
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts.tolist(), [], faces.tolist())
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


#: the data-block collections whose names and counts scene_fingerprint compares
FINGERPRINT_DATA = ("actions", "armatures", "cameras", "collections", "images", "materials", "meshes",
                    "node_groups", "objects")


def _action_keys(action):
    """{(slot, data path, index): key count} of an Action (layered or legacy)."""
    counts = {}
    if hasattr(action, "layers"):
        for layer in action.layers:
            for strip in layer.strips:
                if strip.type != 'KEYFRAME':
                    continue
                for slot in action.slots:
                    bag = strip.channelbag(slot)
                    if bag is not None:
                        for fc in bag.fcurves:
                            counts[(slot.identifier, fc.data_path, fc.array_index)] = len(fc.keyframe_points)
    else:
        for fc in action.fcurves:
            counts[("", fc.data_path, fc.array_index)] = len(fc.keyframe_points)
    return sorted(counts.items())


def _prop(value):
    """A custom property as comparable plain data (IDProperty arrays and groups included)."""
    if hasattr(value, "to_dict"):
        return value.to_dict()
    if hasattr(value, "to_list"):
        return value.to_list()
    return value if isinstance(value, (str, int, float, bool)) or value is None else repr(value)


def scene_fingerprint():
    """What undo must restore exactly: every object (name, type, parent, transform rounded to 1e-5,
    custom properties, active Action), the names and counts of the data-blocks of FINGERPRINT_DATA,
    each Action's fake user and key counts per F-Curve, and the scene's frames, fps and camera."""
    data, scene = bpy.data, bpy.context.scene
    objects = {}
    for o in data.objects:
        anim = o.animation_data
        objects[o.name] = {
            "type": o.type,
            "parent": o.parent.name if o.parent else None,
            "basis": [round(v, 5) for row in o.matrix_basis for v in row],
            "rotation_mode": o.rotation_mode,
            "props": sorted((k, repr(_prop(o[k]))) for k in o.keys()),
            "action": anim.action.name if anim is not None and anim.action is not None else None,
            "collections": sorted(c.name for c in o.users_collection),
        }
    return {
        "objects": objects,
        "data": {kind: sorted(b.name for b in getattr(data, kind)) for kind in FINGERPRINT_DATA},
        "actions": {a.name: (a.use_fake_user, _action_keys(a)) for a in data.actions},
        "scene": (scene.frame_start, scene.frame_end, scene.frame_current, scene.render.fps,
                  scene.render.fps_base, scene.camera.name if scene.camera else None),
    }


def cup_capture(path, start=84, stop=92, resolution=(160, 120)):
    """A small synthetic capture of the cup scenario (core.synth, the big blue cup of
    recordings/cup.mcap): its frames start..stop-1, by default 8 frames of the lift, where the hand
    holds the cup firmly and both move (ground truth /hand/* and /object/pose, object.ply)."""
    from hoi_animator.core.jobs import run
    from hoi_animator.core.synth import synth_capture

    run(synth_capture("cup", str(path), frames=180, resolution=resolution,
                      options={"cup": "cup_big", "color": "blue"}, start=start, stop=stop))
    return path
