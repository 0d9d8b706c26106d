"""`make demo`: the product's main job on bundled data, end to end.

1. (issue #2) Build the default right hand, animate a fist closing and opening,
   export the animation to FBX for game engines, save the .blend and render one
   picture of the posed hand with Cycles on the CPU.
2. (issues #3, #4) Track the hand in the bundled sample capture
   ``sample_scenes/recordings/fist.mcap`` (thesis chapter 4), score it against
   the capture's ground truth (thesis 4.4.1, an error curve like figure 4.10),
   import the tracked recording into Blender (camera, depth points, the hand
   rig animated by the tracker) and export the tracked hand to FBX.
3. (issue #5) A hand pose prior from the cup sample and a grasp of another cup.
4. (issue #6, the product's main job) The whole path on bundled data: render the
   synthetic capture of the cup demonstration (as ``recordings/cup.cmd``), track
   the hand (chapter 4) and the cup (ICP) in it, train the cup (thesis 6.2),
   synthesize the hand of the sample shot ``sample_scenes/cup_pour.blend`` (the
   cup lifted and poured, never observed; thesis 6.3) with that model, export
   the hand to FBX, save the animated .blend, render a contact sheet (Cycles on
   the CPU) and measure every frame (penetration, joint steps).

Run with the bpy module: ``.venv/bin/python sample_scenes/demo.py --out out/demo``.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sample_scenes._bootstrap import load_addon  # noqa: E402


def fist_animation(frames: int):
    """Joint angles (frames, 15, 3) of a fist closing and opening (a cosine ease): the joined fist
    of the fist capture's script (``core.scenarios.FIST``), its thumb on the curled fingers."""
    from hoi_animator.core.scenarios import FIST

    phase = 0.5 - 0.5 * np.cos(np.linspace(0.0, 2.0 * np.pi, frames))  # 0 -> 1 -> 0
    return FIST[None] * phase[:, None, None]


def setup_render(scene, rig, mesh, size=(640, 480), samples=24):
    """Camera framing the hand, a key and a fill light, Cycles on the CPU."""
    import bpy
    from mathutils import Vector

    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = mesh.evaluated_get(depsgraph)
    corners = [evaluated.matrix_world @ Vector(c) for c in evaluated.bound_box]
    centre = sum(corners, Vector()) / 8.0
    radius = max((c - centre).length for c in corners)

    camera = bpy.data.objects.new("Demo Camera", bpy.data.cameras.new("Demo Camera"))
    scene.collection.objects.link(camera)
    camera.data.lens = 50.0
    direction = Vector((-0.5, 1.0, 0.6)).normalized()  # behind the knuckles, a little from above
    camera.location = centre + direction * radius * 3.4
    camera.rotation_euler = (centre - camera.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = camera

    for name, energy, offset in (("Key", 4.0, (1.0, -1.0, 1.5)), ("Fill", 1.2, (-1.5, -0.5, 0.5))):
        light = bpy.data.objects.new(f"Demo {name}", bpy.data.lights.new(f"Demo {name}", "SUN"))
        light.data.energy = energy
        scene.collection.objects.link(light)
        light.rotation_euler = (-Vector(offset)).to_track_quat("-Z", "Y").to_euler()

    world = bpy.data.worlds.new("Demo World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs[0].default_value = (0.18, 0.2, 0.23, 1.0)
    scene.world = world

    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    try:
        scene.cycles.use_denoising = True
        scene.cycles.denoiser = "OPENIMAGEDENOISE"
    except (AttributeError, TypeError):
        scene.cycles.use_denoising = False


def track_sample(out: Path, frames: int) -> dict:
    """Track the sample capture's hand, score it, import the result into Blender, export FBX."""
    import bpy

    from hoi_animator.core.handmetrics import THESIS_FIST_MM, ErrorSummary, plot_frame_errors
    from hoi_animator.core.handtracking import evaluate_track, track_recording
    from hoi_animator.core.jobs import Progress, drive
    from hoi_animator.hoi_addon.fbx_export import export_hand_fbx
    from hoi_animator.hoi_addon.rig import find_hands

    capture = Path(__file__).resolve().parent / "recordings" / "fist.mcap"
    track_path, plot_path = out / "fist_track.mcap", out / "fist_track_error.png"
    result = drive(track_recording(str(capture), stop=frames, out_path=str(track_path)), Progress("demo: track"))
    evaluation = evaluate_track(str(track_path), str(capture))
    summary = ErrorSummary.of(evaluation.errors).millimetres()
    plot_frame_errors(evaluation.errors, plot_path, title=f"{capture.name}: tracking error",
                      frames=evaluation.frames, reference_mm=THESIS_FIST_MM)
    print(f"demo: tracked {len(result)} frames of {capture.name} ({sum(result.seconds) / len(result):.2f} s "
          f"a frame): frame error mean {summary['mean']:.2f} mm, median {summary['median']:.2f} mm "
          f"(thesis: 1.04, 0.92 mm on 160 frames at 640x480)")

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.hoi.import_recording(filepath=str(track_path))
    rig = find_hands(bpy.context.scene)[0]
    fbx_path, blend_path = out / "tracked_hand.fbx", out / "tracked.blend"
    export_hand_fbx(bpy.context, str(fbx_path), rig=rig, preset="RIGIFY")
    bpy.ops.wm.save_as_mainfile(filepath=str(blend_path))
    print(f"demo: imported the tracked hand into {blend_path} and exported {fbx_path}")
    return {"track": track_path, "plot": plot_path, "blend": blend_path, "fbx": fbx_path}


def grasp_sample(out: Path) -> dict:
    """Learn a prior from the cup sample's ground truth and synthesize a grasp of another cup."""
    import bpy

    from hoi_animator.core.anatomy import default_anatomy
    from hoi_animator.core.jobs import Progress, drive
    from hoi_animator.core.prior import iter_build_prior
    from hoi_animator.core.scanning import read_mesh
    from hoi_animator.core.warp import MeshWarp, read_correspondences
    from hoi_animator.core.graspmetrics import ObjectSurface, write_grasp
    from hoi_animator.core.grasp import synthesize_grasp
    from hoi_animator.hoi_addon.actions import write_pose_action
    from hoi_animator.hoi_addon.rig import build_hand

    here = Path(__file__).resolve().parent
    capture = here / "recordings" / "cup.mcap"
    prior_path, grasp_path, blend_path = out / "cup_prior.npz", out / "cup_medium_grasp.json", out / "grasp.blend"
    prior = drive(iter_build_prior([str(capture)]), Progress("demo: prior", unit="sequences"))
    prior.save(prior_path)
    target = here / "meshes" / "cup_medium.ply"
    vertices, faces = read_mesh(target)
    warp = MeshWarp.fit(prior.mesh_vertices, prior.mesh_faces, vertices, faces,
                        read_correspondences(here / "correspondences" / "cup_big_to_cup_medium.json"))
    hand = default_anatomy()
    grasp = synthesize_grasp(prior.retargeted(hand).warped(warp), hand, ObjectSurface(vertices, faces, str(target)))
    write_grasp(grasp_path, hand, grasp.segment_poses, grasp.metrics)
    m = grasp.metrics
    print(f"demo: a prior from {capture.name} ({len(prior.samples)} held frames of the big cup) gave a grasp "
          f"of the medium cup in {grasp.seconds:.2f} s: penetration {m['max_penetration_mm']:.2f} mm, "
          f"anatomical violation {m['anatomical_violation_deg']:.1f} deg")

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.hoi.import_scan(filepath=str(target))
    rig, _ = build_hand(bpy.context, hand, name="HOI Hand")
    write_pose_action(rig, grasp.pose, frame_start=1, name="HOI_grasp")
    bpy.ops.wm.save_as_mainfile(filepath=str(blend_path))
    print(f"demo: the grasp on the medium cup in {blend_path}")
    return {"prior": prior_path, "grasp": grasp_path, "blend": blend_path}


def animate_sample(out: Path, engine: str = "cycles") -> dict:
    """Issue #6's whole path: capture -> tracking -> training -> synthesis on cup_pour -> outputs."""
    import shutil

    from hoi_animator.core import objecttracking
    from hoi_animator.core.animation import iter_train_object, plot_training
    from hoi_animator.core.handtracking import evaluate_track, track_recording
    from hoi_animator.core.handmetrics import ErrorSummary
    from hoi_animator.core.jobs import Progress, drive
    from hoi_animator.core.scanning import read_mesh
    from hoi_animator.core.synth import parse_resolution, synth_capture
    from hoi_animator.hoi_addon.shots import animate_shot

    here = Path(__file__).resolve().parent
    capture = out / "cup_capture.mcap"
    # the same capture as recordings/cup.mcap (recordings/cup.cmd), rendered here from its script
    drive(synth_capture("cup", str(capture), frames=180, seed=0, resolution=parse_resolution("320x240"),
                        noise="default", options={"cup": "cup_big", "color": "blue"}), Progress("demo: capture"))
    hand_track, object_track = out / "cup_hand_track.mcap", out / "cup_object_track.mcap"
    drive(track_recording(str(capture), out_path=str(hand_track)), Progress("demo: track the hand"))
    error = ErrorSummary.of(evaluate_track(str(hand_track), str(capture)).errors).millimetres()
    drive(objecttracking.track_recording(str(capture), out_path=str(object_track)), Progress("demo: track the cup"))
    models = out / "models"
    models.mkdir(exist_ok=True)
    model = drive(iter_train_object([str(hand_track)], [str(object_track)],
                                    mesh=read_mesh(here / "meshes" / "cup_big.ply"), name="cup_big"),
                  Progress("demo: train"))
    model_path = models / "cup_big.hoimodel"        # where cup_pour.blend's hoi_model points (//models/)
    model.save(model_path)
    (models / "plots").mkdir(exist_ok=True)
    plots = plot_training(model, models / "plots")
    print(f"demo: tracked the hand in {capture.name} (frame error mean {error['mean']:.1f} mm against the "
          f"capture's ground truth) and the cup; trained {model_path.name}: states "
          f"{', '.join(s.name for s in model.states)}, {len(model.transitions)} transitions, {len(plots)} plots")

    shot = out / "cup_pour.blend"
    shutil.copyfile(here / "cup_pour.blend", shot)
    result = animate_shot(shot, export=out / "cup_pour_hand.fbx", render_dir=out,
                          save=out / "cup_pour_animated.blend", frames=8, engine=engine, tile=(320, 180),
                          metrics_dir=out)
    m = result["metrics"]
    print(f"demo: synthesized {result['frame_count']} frames of {result['hand']!r} for the poured cup "
          f"(action {result['action']!r}) in {result['seconds']['synthesize']:.1f} s: max penetration "
          f"{m['max_penetration_mm']:.2f} mm ({m['frames_over_2mm']} frames over 2 mm), max joint step "
          f"{m['max_joint_step_deg']:.1f} deg between frames")
    return {"capture": capture, "hand_track": hand_track, "object_track": object_track, "model": model_path,
            "fbx": Path(result["fbx"]), "blend": Path(result["saved"]), "sheet": Path(result["png"]),
            "metrics": Path(result["metrics_json"]), "metrics_png": Path(result["metrics_png"])}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    parser.add_argument("--frames", type=int, default=48, help="length of the fist animation (24 fps)")
    parser.add_argument("--no-render", action="store_true", help="skip the Cycles picture")
    parser.add_argument("--track-frames", type=int, default=40,
                        help="frames of the sample capture to track (default 40; 0 skips tracking)")
    parser.add_argument("--no-animate", action="store_true",
                        help="skip issue #6's path (capture, tracking, training, synthesis of cup_pour)")
    parser.add_argument("--sheet-engine", choices=("cycles", "workbench"), default="cycles",
                        help="renderer of the cup_pour contact sheet (default cycles, on the CPU)")
    args = parser.parse_args(argv)
    started = time.perf_counter()

    import bpy

    addon = load_addon()
    addon.register()
    from hoi_animator.core.anatomy import default_anatomy
    from hoi_animator.core.kinematics import HandPose
    from hoi_animator.hoi_addon.actions import write_pose_action
    from hoi_animator.hoi_addon.fbx_export import export_hand_fbx
    from hoi_animator.hoi_addon.rig import build_hand

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = 24

    anatomy = default_anatomy("right")
    rig, mesh = build_hand(bpy.context, anatomy, name="HOI Hand")
    # stand the hand up, palm facing -Y (the rig's +Z is palmar, +Y the fingers)
    rig.rotation_euler = (np.radians(90.0), 0.0, 0.0)
    angles = fist_animation(args.frames)
    pose = HandPose(np.broadcast_to(np.eye(4), (args.frames, 4, 4)).copy(), angles)
    action = write_pose_action(rig, pose, frame_start=1, name="HOI_fist")
    scene.frame_start, scene.frame_end = 1, args.frames
    print(f"demo: built a {anatomy.side} hand ({len(mesh.data.vertices)} vertices) "
          f"and keyed {args.frames} frames into the action {action.name!r}")

    fbx_path = out / "hand.fbx"
    export_hand_fbx(bpy.context, str(fbx_path), rig=rig, preset="RIGIFY")
    print(f"demo: exported {fbx_path}")

    png_path = out / "hand.png"
    if not args.no_render:
        scene.frame_set(args.frames // 2)  # the fist closed
        setup_render(scene, rig, mesh)
        scene.render.filepath = str(png_path)
        bpy.ops.render.render(write_still=True)
        print(f"demo: rendered {png_path}")

    blend_path = out / "hand.blend"
    scene.frame_set(1)
    bpy.ops.wm.save_as_mainfile(filepath=str(blend_path))
    print(f"demo: saved {blend_path}")

    tracked = track_sample(out, args.track_frames) if args.track_frames > 0 else None
    grasped = grasp_sample(out)
    animated = None if args.no_animate else animate_sample(out, engine=args.sheet_engine)

    print(f"\nHOI Animator demo finished in {time.perf_counter() - started:.1f} s. Outputs:")
    print(f"  FBX (rigged hand, fist animation, Rigify bone names): {fbx_path}")
    print(f"  Blender scene:                                       {blend_path}")
    if not args.no_render:
        print(f"  Picture (Cycles, CPU):                               {png_path}")
    if tracked:
        print(f"  Tracked hand (MCAP, /hand/* per frame):              {tracked['track']}")
        print(f"  Tracking error curve (thesis fig. 4.10):             {tracked['plot']}")
        print(f"  Tracked scene (camera, depth points, animated rig):  {tracked['blend']}")
        print(f"  Tracked hand FBX:                                    {tracked['fbx']}")
    print(f"  Hand pose prior (cup sample, thesis 5.2):            {grasped['prior']}")
    print(f"  Grasp of the medium cup (shared/spec/grasp.md):      {grasped['grasp']}")
    print(f"  Grasp scene (cup and posed hand):                    {grasped['blend']}")
    if animated:
        print("  Hand animation from the keyed cup (issue #6, cup_pour):")
        print(f"    synthetic capture of the demonstration (MCAP):     {animated['capture']}")
        print(f"    tracked hand and tracked cup (MCAP):               {animated['hand_track']}")
        print(f"                                                       {animated['object_track']}")
        print(f"    trained cup model (thesis 6.2) and its plots:      {animated['model']}")
        print(f"    synthesized hand, FBX:                             {animated['fbx']}")
        print(f"    animated scene (.blend):                           {animated['blend']}")
        print(f"    contact sheet (Cycles, CPU):                       {animated['sheet']}")
        print(f"    metrics of every frame (JSON, PNG):                {animated['metrics']}")
        print(f"                                                       {animated['metrics_png']}")
    addon.unregister()
    return 0


if __name__ == "__main__":
    sys.exit(main())
