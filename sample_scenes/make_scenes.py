"""Regenerate the four sample scenes ``sample_scenes/<shot>.blend`` and their models (issue #6).

Each scene opens with the object keyed as an artist would (``shared/spec/scene.md``) and its
trained model beside it; the artist presses *Synthesize Hand*. The shots themselves (keys,
articulation, contact empties, how each model is trained) are data in
``sample_scenes/shots.py``; this script

1. trains every shot's model (``shots.train_model``: from the bundled recording, or the
   pestle from one frame of its scenario) into ``sample_scenes/models/<object>.hoimodel`` with
   its training plots in ``sample_scenes/models/plots/``;
2. builds each scene from an empty file: the object's mesh from ``core.objects`` (one material
   per part colour; an articulated part is a child mesh whose rotation or location a driver
   takes from the object's ``hoi_articulation_<name>``, so the lid and the lens move in the
   viewport and in renders), its location / rotation keys (Bezier, flat handles a third of the
   interval long: see shots.py), the keyed articulation, ``hoi_model =
   '//models/<object>.hoimodel'``, the contact Empties parented to the object, passive objects
   (the mortar), a table top, a HOI hand (``hoi.add_hand``) whose ``hoi_object`` names the
   object, the frame range at 30 fps, a camera and lights for Cycles on the CPU;
3. saves it compressed with relative paths (no synthesized Action: that is the artist's step)
   and writes ``sample_scenes/README.md`` with the sizes.

    .venv/bin/python sample_scenes/make_scenes.py                 # models and scenes
    .venv/bin/python sample_scenes/make_scenes.py cup_pour        # only this shot
    .venv/bin/python sample_scenes/make_scenes.py --keep-models   # scenes only, committed models
    .venv/bin/python sample_scenes/make_scenes.py --render DIR    # also one low-resolution picture each
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sample_scenes import shots as shots_module  # noqa: E402
from sample_scenes._bootstrap import load_addon  # noqa: E402

SCENES = ROOT / "sample_scenes"
MODELS = SCENES / "models"
PLOTS = MODELS / "plots"
BLEND_LIMIT = 3_000_000
MODEL_LIMIT = 2_000_000

# -- models -----------------------------------------------------------------------------------------
def train(shot, quiet=False):
    """Train and save the shot's model and its plots; returns (model path, plot paths, seconds)."""
    from core.animation import plot_training

    began = time.perf_counter()

    def progress(step, total, label):
        if not quiet:
            print(f"  train {shot.object}: [{step}/{total}] {label}", flush=True)

    model = shots_module.train_model(shot, progress)
    MODELS.mkdir(parents=True, exist_ok=True)
    model.save(shot.model_path)
    PLOTS.mkdir(parents=True, exist_ok=True)
    plots = plot_training(model, PLOTS)
    return shot.model_path, plots, time.perf_counter() - began


# -- the scene ----------------------------------------------------------------------------------------
def _material(name, rgb):
    from hoi_animator.hoi_addon.materials import principled_material

    material, _ = principled_material(name, (float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0), 0.45)
    return material


def _mesh_object(name, vertices, faces, colors, collection, label):
    """A mesh object from (V, 3) vertices, (T, 3) faces and (T, 3) face colours (one material each)."""
    import bpy

    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.asarray(vertices, float).tolist(), [], np.asarray(faces, int).tolist())
    keys = [tuple(np.round(c, 4)) for c in np.asarray(colors, float)]
    palette = sorted(set(keys))
    for i, rgb in enumerate(palette):
        mesh.materials.append(_material(f"{label} {i}", rgb))
    mesh.polygons.foreach_set("material_index", np.array([palette.index(k) for k in keys], np.int32))
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def _drive(child, path, index, owner, prop, expression, variable):
    driver = child.driver_add(path, index).driver
    driver.type = 'SCRIPTED'
    var = driver.variables.new()
    var.name = variable
    var.type = 'SINGLE_PROP'
    var.targets[0].id_type = 'OBJECT'
    var.targets[0].id = owner
    var.targets[0].data_path = f'["{prop}"]'
    driver.expression = expression
    return driver


def build_object(shot, collection):
    """The keyed object (its fixed parts; moving parts as driven children); returns it."""
    from core.objects import make_object
    from hoi_animator.hoi_addon.scene_input import ARTICULATION_PREFIX

    model = make_object(shot.object, shot.color)
    moving = shots_module.MOVING_PARTS.get(shot.object, {})
    fixed = shots_module.fixed_part_names(shot)
    obj = _mesh_object(shot.object_label, *shots_module.parts_mesh(model, fixed), collection, shot.object_label)
    for art_name, (suffix, parts) in moving.items():
        art = model.articulations[art_name]
        v, f, c = shots_module.parts_mesh(model, parts)
        prop = ARTICULATION_PREFIX + art_name
        if art.kind == "hinge":
            # the part's origin on the hinge axis; a turn by d about the axis is Euler X -d (axis -X)
            if not np.allclose(np.abs(art.axis), (1.0, 0.0, 0.0)):
                raise ValueError(f"{shot.object}: only hinges about X are built")
            child = _mesh_object(f"{shot.object_label} {suffix}", v - art.origin, f, c, collection,
                                 f"{shot.object_label} {suffix}")
            child.parent = obj
            child.location = art.origin.tolist()
            _drive(child, "rotation_euler", 0, obj, prop, ("-" if art.axis[0] < 0 else "") + art_name, art_name)
        else:
            axis = int(np.argmax(np.abs(art.axis)))
            if not np.isclose(abs(art.axis[axis]), 1.0):
                raise ValueError(f"{shot.object}: only slides along an axis are built")
            child = _mesh_object(f"{shot.object_label} {suffix}", v, f, c, collection,
                                 f"{shot.object_label} {suffix}")
            child.parent = obj
            _drive(child, "location", axis, obj, prop, ("-" if art.axis[axis] < 0 else "") + art_name, art_name)
    return obj


def _fcurves(obj):
    anim = obj.animation_data
    if anim is None or anim.action is None:
        return []
    action, slot = anim.action, anim.action_slot
    if not hasattr(action, "layers"):
        return list(action.fcurves)
    out = []
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot)
            if bag is not None:
                out.extend(bag.fcurves)
    return out


def flat_handles(fcurve):
    """Bezier keys with flat FREE handles a third of the interval long (shots.py's evaluation)."""
    points = fcurve.keyframe_points
    xs = [p.co[0] for p in points]
    for i, p in enumerate(points):
        left = xs[i] - xs[i - 1] if i > 0 else (xs[1] - xs[0] if len(xs) > 1 else 1.0)
        right = xs[i + 1] - xs[i] if i + 1 < len(xs) else left
        p.interpolation = 'BEZIER'
        p.handle_left_type = 'FREE'
        p.handle_right_type = 'FREE'
        y = p.co[1]
        p.handle_left = (xs[i] - left / 3.0, y)
        p.handle_right = (xs[i] + right / 3.0, y)


def key_object(shot, obj):
    from hoi_animator.hoi_addon.scene_input import ARTICULATION_PREFIX

    obj.rotation_mode = 'XYZ'
    for frame, location, rotation in shot.object_keys:
        obj.location, obj.rotation_euler = tuple(location), tuple(rotation)
        obj.keyframe_insert("location", frame=frame)
        obj.keyframe_insert("rotation_euler", frame=frame)
    for name, keys in shot.articulation_keys.items():
        prop = ARTICULATION_PREFIX + name
        obj[prop] = float(keys[0][1])
        for frame, value in keys:
            obj[prop] = float(value)
            obj.keyframe_insert(f'["{prop}"]', frame=frame)
    for fc in _fcurves(obj):
        flat_handles(fc)


def add_contacts(shot, obj, collection):
    import bpy

    from hoi_animator.hoi_addon.scene_input import PROP_CONTACT, PROP_SEGMENT

    empties = []
    for i, (segment, point, keys) in enumerate(shot.contacts):
        empty = bpy.data.objects.new(shots_module.contact_name(shot, i), None)
        collection.objects.link(empty)
        empty.parent = obj                      # parent inverse identity: location in the object frame
        empty.location = tuple(point)
        empty.empty_display_type = 'SPHERE'
        empty.empty_display_size = 0.003
        empty[PROP_SEGMENT] = segment
        for frame, value in keys:
            empty[PROP_CONTACT] = float(value)
            empty.keyframe_insert(f'["{PROP_CONTACT}"]', frame=frame)
        for fc in _fcurves(empty):
            for p in fc.keyframe_points:
                p.interpolation = 'CONSTANT'
        empties.append(empty)
    return empties


def _look_at(obj, target):
    from mathutils import Vector

    obj.rotation_euler = (Vector(target) - obj.location).to_track_quat('-Z', 'Y').to_euler()


def add_stage(shot, scene, collection):
    """Table top, camera, lights, world, Cycles on the CPU."""
    import bpy

    if shot.table:
        half = (0.45, 0.35)
        _mesh_object("Table", [(-half[0], -half[1], 0.0), (half[0], -half[1], 0.0),
                                       (half[0], half[1], 0.0), (-half[0], half[1], 0.0)],
                             [(0, 1, 2), (0, 2, 3)], [(0.62, 0.45, 0.27)] * 2, collection, "Table")
    location, target, lens = shot.camera
    camera = bpy.data.objects.new("Shot Camera", bpy.data.cameras.new("Shot Camera"))
    collection.objects.link(camera)
    camera.location = tuple(location)
    camera.data.lens = float(lens)
    camera.data.clip_start = 0.01
    _look_at(camera, target)
    scene.camera = camera
    for name, energy, direction in (("Key Light", 3.5, (0.6, -0.8, -1.0)), ("Fill Light", 1.0, (-1.0, 0.3, -0.4))):
        light = bpy.data.objects.new(name, bpy.data.lights.new(name, 'SUN'))
        light.data.energy = energy
        collection.objects.link(light)
        from mathutils import Vector

        light.rotation_euler = Vector(direction).to_track_quat('-Z', 'Y').to_euler()
    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs[0].default_value = (0.2, 0.22, 0.25, 1.0)
    scene.world = world
    scene.render.engine = 'CYCLES'
    scene.cycles.device = 'CPU'
    scene.cycles.samples = 16
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = 640, 360
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = 'PNG'


def build_scene(shot):
    """Build the shot in the current (empty) file; returns (hand rig, object)."""
    import bpy

    from hoi_animator.hoi_addon.scene_input import PROP_MODEL, PROP_OBJECT

    context = bpy.context
    scene = context.scene
    scene.name = shot.name
    scene.frame_start, scene.frame_end = shot.frame_start, shot.frame_end
    scene.render.fps, scene.render.fps_base = shots_module.FPS, 1.0
    collection = bpy.data.collections.new(shot.object_label)
    scene.collection.children.link(collection)
    obj = build_object(shot, collection)
    obj[PROP_MODEL] = f"//models/{shot.model}"
    key_object(shot, obj)
    add_contacts(shot, obj, collection)
    from core.objects import make_object

    for name, label, location, rotation, color in shot.passive:
        v, f, _ = make_object(name, color).mesh()
        passive = _mesh_object(label, v, f, make_object(name, color).face_colors(), collection, label)
        passive.location, passive.rotation_euler = tuple(location), tuple(rotation)
    add_stage(shot, scene, collection)
    scene.cursor.location = tuple(shot.hand_location)
    if bpy.ops.hoi.add_hand() != {'FINISHED'}:
        raise RuntimeError("hoi.add_hand failed")
    rig = context.view_layer.objects.active
    rig[PROP_OBJECT] = obj.name
    scene.cursor.location = (0.0, 0.0, 0.0)
    scene.frame_set(shot.frame_start)
    return rig, obj


def save(path):
    import bpy

    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=True, relative_remap=True)


# -- README -------------------------------------------------------------------------------------------
def write_readme(shots, trained: dict) -> None:
    def size(path):
        return f"{path.stat().st_size / 1e6:.2f} MB" if path.exists() else "missing"

    lines = ["# Sample scenes", "",
             "What a new user opens first. Four shots of thesis chapter 6 (issue #6): each `.blend` opens",
             "with the object keyed as an artist keys it (`shared/spec/scene.md`: the keyed pose,",
             "`hoi_articulation_<name>`, contact Empties with `hoi_segment` / `hoi_contact`, `hoi_model`",
             "naming its trained model in `models/`) and a HOI hand whose `hoi_object` names the object.",
             "There is no hand animation in the files: press *Synthesize Hand* (sidebar, HOI tab, Animate)",
             "or run `hoi animate SHOT.blend`. A camera and lights are set up for Cycles on the CPU.", "",
             "| scene | frames | what | thesis | model (trained from) | sizes |", "|---|---|---|---|---|---|"]
    for s in shots:
        t = s.training
        source = (f"`recordings/{t['recording']}`" if "recording" in t else
                  f"frame {t['frames'][0]} of the `{t['scenario']}` scenario (`single_state`)")
        lines.append(f"| `{s.name}.blend` | {s.frame_start}-{s.frame_end} ({s.frame_count}) | {s.what} | "
                     f"fig. {s.thesis} | `models/{s.model}` ({source}) | {size(s.blend_path)}, model "
                     f"{size(s.model_path)} |")
    lines += ["", "The shots are data in `shots.py` (object keys, articulation keys, contact empties, how",
              "each model is trained); `shots.object_animation(shot)` gives a shot's",
              "`core.synthesis.ObjectAnimation` without Blender, equal to what the add-on reads from the",
              "`.blend` (keys are Bezier with flat handles a third of the interval long, which evaluate to a",
              "smoothstep; `tests/blender/test_sample_scenes.py` checks the match within 1e-6).",
              "The phone's lid and the camera's lens are child meshes driven by the object's",
              "`hoi_articulation_<name>`, so they move in the viewport and in renders, and the scene reader",
              "gives them (with the object's own mesh) to the synthesis's intersection avoidance.",
              "`tests/blender/test_sample_scenes.py` synthesizes every scene headless, exports FBX and",
              "measures contact (goal 2 mm) and penetration (goal 2 mm) on every frame (`pytest -s` prints them).",
              "",
              "Notes:", "",
              "* `cup_pour`: the demonstration's grasp reaches about 6 mm below the cup's foot (there was no",
              "  table in it), so the fingers dip into the table top while the cup stands on it.",
              "* `phone_dial`: the phone lies in the hand from the first frame (the model has seen it only",
              "  held): it starts 7 cm above the table, where the hand rests on the table top.",
              "* `mortar_pestle`: the mortar is a passive mesh (no `hoi_model`, not parented to the pestle, so",
              "  neither synthesis nor the tests look at it); the pestle's model has one state, learned from a",
              "  single frame (thesis figure 6.10).", "",
              "Regenerate (models, plots, scenes, this file) from the repository's root:", "",
              "    .venv/bin/python sample_scenes/make_scenes.py", "",
              "`--keep-models` rebuilds the scenes with the committed models; `--render DIR` renders one",
              "low-resolution picture per scene. Training plots (thesis figures 6.4, 6.6, 6.9) are in",
              "`models/plots/`.", "",
              "Other folders: `recordings/` (synthetic captures, `make_recordings.py`), `meshes/` (the",
              "procedural objects as PLY), `correspondences/` (cup warps, `make_correspondences.py`).", ""]
    (SCENES / "README.md").write_text("\n".join(lines))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", metavar="SHOT",
                        help=f"shots to make (default all: {', '.join(shots_module.SHOT_NAMES)})")
    parser.add_argument("--keep-models", action="store_true", help="use the committed models, do not train")
    parser.add_argument("--render", metavar="DIR", help="render one 320x180 picture per scene into DIR")
    parser.add_argument("-q", "--quiet", action="store_true")
    args = parser.parse_args(argv)
    all_shots = shots_module.make_shots()
    names = args.names or list(shots_module.SHOT_NAMES)
    unknown = [n for n in names if n not in all_shots]
    if unknown:
        parser.error(f"unknown shot {unknown[0]!r}; choose from {', '.join(shots_module.SHOT_NAMES)}")

    import bpy

    addon = load_addon()
    addon.register()
    failures = 0
    trained = {}
    try:
        for name in names:
            shot = all_shots[name]
            if not args.keep_models:
                path, plots, seconds = train(shot, args.quiet)
                trained[name] = path
                print(f"{name}: trained {path.relative_to(ROOT)} in {seconds:.1f} s "
                      f"({path.stat().st_size / 1e6:.2f} MB), {len(plots)} plots")
            elif not shot.model_path.exists():
                print(f"{name}: {shot.model_path} is missing; run without --keep-models", file=sys.stderr)
                return 2
            bpy.ops.wm.read_homefile(use_empty=True)
            build_scene(shot)
            save(shot.blend_path)
            size = shot.blend_path.stat().st_size
            model_size = shot.model_path.stat().st_size
            print(f"{name}: wrote {shot.blend_path.relative_to(ROOT)} ({size / 1e6:.2f} MB), frames "
                  f"{shot.frame_start}-{shot.frame_end}")
            if size > BLEND_LIMIT or model_size > MODEL_LIMIT:
                print(f"{name}: too large (scene limit {BLEND_LIMIT / 1e6:.0f} MB, model limit "
                      f"{MODEL_LIMIT / 1e6:.0f} MB)", file=sys.stderr)
                failures += 1
            if args.render:
                out = Path(args.render).resolve()
                out.mkdir(parents=True, exist_ok=True)
                scene = bpy.context.scene
                scene.render.resolution_x, scene.render.resolution_y = 320, 180
                scene.cycles.samples = 8
                scene.frame_set((shot.frame_start + shot.frame_end) // 2)
                scene.render.filepath = str(out / f"{name}.png")
                bpy.ops.render.render(write_still=True)
                print(f"{name}: rendered {scene.render.filepath}")
        write_readme(list(all_shots.values()), trained)
    finally:
        addon.unregister()
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
