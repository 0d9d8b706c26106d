"""hoi animate's Blender side: hoi_addon.shots.animate_shot, the contact sheet, and the command end to end.

The shot is built here as in test_synthesize_hand.py, shorter (40 frames): the camera mesh of
core.objects keyed over the frames, a keyed ``hoi_articulation_lens``, ``hoi_model`` naming a
model trained on the camera scenario (beside the .blend, ``//camera.hoimodel``), and a hand from
hoi.add_hand; saved to tmp_path. Renders use Workbench and 4 small tiles to stay fast.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest
from PIL import Image

from tests.blender import fbx_tools
from tests.blender.scene_tools import camera_object

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER = ROOT / ".venv" / "bin" / "hoi"
FRAMES = 40
TILE = (160, 120)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory, addon):
    from hoi_animator.core.animation import demonstration_from_scenario, train_object
    from hoi_animator.core.scenarios import make_scenario

    path = tmp_path_factory.mktemp("shots_model") / "camera.hoimodel"
    train_object([demonstration_from_scenario(make_scenario("camera"))]).save(path)
    return path


_camera_object = camera_object


def build_scene(hand=True, model="//camera.hoimodel"):
    """The shot in the current (fresh) file; returns (rig or None, object or None)."""
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, FRAMES
    scene.render.fps = 30
    rig = obj = None
    if hand:
        assert bpy.ops.hoi.add_hand() == {'FINISHED'}
        rig = bpy.context.view_layer.objects.active
    obj = _camera_object()
    if model is not None:
        obj["hoi_model"] = model
    for frame, loc, rot in ((1, (0.0, 0.0, 0.1), (0.0, 0.0, 0.0)), (FRAMES, (0.05, 0.0, 0.1), (0.0, 0.1, 0.4))):
        obj.location, obj.rotation_euler = loc, rot
        obj.keyframe_insert("location", frame=frame)
        obj.keyframe_insert("rotation_euler", frame=frame)
    obj["hoi_articulation_lens"] = 0.0
    for frame, value in ((1, 0.0), (10, 0.0), (20, 0.02), (FRAMES, 0.02)):
        obj["hoi_articulation_lens"] = value
        obj.keyframe_insert('["hoi_articulation_lens"]', frame=frame)
    scene.frame_set(5)
    return rig, obj


def save_scene(folder: Path, model_file, name="shot.blend", **kwargs) -> Path:
    """Build the shot in a fresh file and save it as folder/name with the model beside it."""
    bpy.ops.wm.read_homefile(use_empty=True)
    target = folder / "camera.hoimodel"
    if not target.exists():
        target.write_bytes(Path(model_file).read_bytes())
    build_scene(**kwargs)
    path = folder / name
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    return path


def file_state(path: Path):
    info = path.stat()
    return path.read_bytes(), info.st_mtime_ns


def listing(folder: Path):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def check_sheet(path, tiles, columns, tile=TILE):
    """The PNG has columns x rows tiles of ``tile`` pixels, and every tile shows something."""
    from PIL import Image

    rows = -(-tiles // columns)
    with Image.open(path) as image:
        assert image.size == (columns * tile[0], rows * tile[1])
        pixels = np.asarray(image.convert("RGB"), dtype=float)
    for i in range(tiles):
        r, c = divmod(i, columns)
        # below the frame label: the rendered hand and object
        block = pixels[r * tile[1] + tile[1] // 4:(r + 1) * tile[1], c * tile[0]:(c + 1) * tile[0]]
        assert block.std() > 10.0, f"tile {i} is uniform (std {block.std():.1f})"


def check_fbx(path):
    counts = fbx_tools.info_counts(path)
    assert counts.get("Bones", 0) >= 16, counts
    assert counts.get("Animations", 0) == 1, counts


# -- contact sheet ------------------------------------------------------------------------------------------------
def scene_fingerprint():
    scene = bpy.context.scene
    render = scene.render
    data = bpy.data
    return {kind: sorted(b.name for b in getattr(data, kind))
            for kind in ("objects", "cameras", "lights", "worlds", "images", "meshes", "actions")} | {
        "frame": (scene.frame_current, scene.frame_subframe),
        "camera": scene.camera.name if scene.camera else None,
        "world": scene.world.name if scene.world else None,
        "render": (render.engine, render.resolution_x, render.resolution_y, render.resolution_percentage,
                   render.filepath, render.film_transparent, render.image_settings.file_format,
                   render.image_settings.color_mode, render.use_compositing),
        "cycles": (scene.cycles.samples, scene.cycles.device, scene.cycles.use_denoising),
    }


def test_pick_frames(addon):
    from hoi_animator.hoi_addon.contact_sheet import pick_frames

    assert pick_frames(1, 40, 4) == [1, 14, 27, 40]
    assert pick_frames(1, 250) == [1, 37, 72, 108, 143, 179, 214, 250]
    assert pick_frames(5, 7, 8) == [5, 6, 7]
    assert pick_frames(3, 3, 1) == [3]


def test_frame_points_sees_every_point(addon):
    from hoi_animator.hoi_addon.contact_sheet import frame_points

    points = np.random.default_rng(3).uniform(-0.1, 0.1, (50, 3)) + (0.2, 0.0, 0.1)
    matrix, distance, radius = frame_points(points, aspect=4 / 3, margin=1.0)
    local = (points - matrix[:3, 3]) @ matrix[:3, :3]  # in the camera frame: looking down -z
    depth = -local[:, 2]
    assert (depth > 0).all()
    half = np.arctan(18.0 / 50.0)
    assert (np.abs(local[:, 0]) <= depth * np.tan(half) + 1e-9).all()
    assert (np.abs(local[:, 1]) <= depth * np.tan(half) * 0.75 + 1e-9).all()
    assert np.isclose(np.abs(local[:, :2]) / depth[:, None] / [np.tan(half), 0.75 * np.tan(half)], 1.0).any()


@pytest.mark.parametrize("engine", ["workbench", "cycles"])
def test_contact_sheet_renders_and_leaves_the_scene_as_it_was(fresh_file, model_file, tmp_path, engine):
    from hoi_animator.hoi_addon.contact_sheet import render_contact_sheet

    build_scene(model=str(model_file))
    assert bpy.ops.hoi.synthesize_hand() == {'FINISHED'}
    scene = fresh_file.scene
    scene.render.engine = "BLENDER_EEVEE" if engine == "workbench" else "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.filepath = 1000, "//renders/"
    before = scene_fingerprint()
    assert before["camera"] is None and before["world"] is None and not before["lights"]
    lines = []
    tile = (64, 48) if engine == "cycles" else TILE
    out = tmp_path / "sheet.png"
    result = render_contact_sheet(scene, out, frames=[1, 20, 40], tile=tile, engine=engine, columns=2,
                                  samples=4, progress=lines.append)
    assert scene_fingerprint() == before
    assert result["frames"] == [1, 20, 40] and result["size"] == (2 * tile[0], 2 * tile[1])
    assert result["camera"] == "frame" and (result["rows"], result["columns"]) == (2, 2)
    assert len(lines) == 3 and lines[-1].startswith("hoi animate: render: [3/3]")
    check_sheet(out, 3, 2, tile)
    assert listing(tmp_path) == ["sheet.png"]  # the tiles' temporary files are gone


def test_contact_sheet_uses_the_scene_camera(fresh_file, model_file, tmp_path):
    from hoi_animator.hoi_addon.contact_sheet import render_contact_sheet

    build_scene(model=str(model_file))
    scene = fresh_file.scene
    camera = bpy.data.objects.new("Shot Camera", bpy.data.cameras.new("Shot Camera"))
    scene.collection.objects.link(camera)
    camera.location = (0.02, -0.6, 0.3)
    camera.rotation_euler = (1.1, 0.0, 0.0)
    scene.camera = camera
    scene.render.resolution_x, scene.render.resolution_y = 640, 360
    before = scene_fingerprint()
    result = render_contact_sheet(scene, tmp_path / "sheet.png", frames=2, tile=TILE, engine="workbench")
    assert result["camera"] == "scene" and result["frames"] == [1, FRAMES]
    assert result["size"] == (2 * TILE[0], 90)  # the scene's 16:9, the tile's width
    from PIL import Image

    with Image.open(tmp_path / "sheet.png") as image:
        assert image.size == (2 * TILE[0], 90)
    assert scene_fingerprint() == before
    result = render_contact_sheet(scene, tmp_path / "framed.png", frames=2, tile=TILE, engine="workbench",
                                  camera="frame")
    assert result["camera"] == "frame" and scene_fingerprint() == before
    check_sheet(tmp_path / "framed.png", 2, 2)


def test_contact_sheet_bad_input_changes_nothing(fresh_file, model_file, tmp_path):
    from hoi_animator.core.errors import ExportError, InvalidInputError
    from hoi_animator.hoi_addon.contact_sheet import render_contact_sheet

    build_scene(model=str(model_file))
    scene = fresh_file.scene
    before = scene_fingerprint()
    for kwargs, error, match in (
            ({"engine": "eevee"}, InvalidInputError, "unknown render engine 'eevee'.*cycles or workbench"),
            ({"tile": (4, 4)}, InvalidInputError, "16 to 4096 pixels"),
            ({"frames": 0}, InvalidInputError, "tiles >= 1"),
            ({"columns": 0}, InvalidInputError, "columns >= 1"),
            ({"path": tmp_path / "nowhere" / "s.png"}, ExportError, "nowhere does not exist")):
        args = {"path": tmp_path / "s.png", "engine": "workbench"} | kwargs
        with pytest.raises(error, match=match):
            render_contact_sheet(scene, **args)
        assert scene_fingerprint() == before
    assert listing(tmp_path) == []


# -- animate_shot ------------------------------------------------------------------------------------------------
def test_animate_shot_writes_every_output_and_never_the_input(addon, model_file, tmp_path):
    from hoi_animator.hoi_addon.shots import animate_shot

    blend = save_scene(tmp_path, model_file)
    before = file_state(blend)
    out = tmp_path / "out"
    out.mkdir()
    lines = []
    result = animate_shot(blend, export=out / "shot.fbx", render_dir=out, save=out / "animated.blend", frames=4,
                          engine="workbench", tile=TILE, progress=lines.append)
    assert file_state(blend) == before
    assert result["action"] == "HOI_Camera Body_1" and result["hand"] == "HOI Hand.R"
    assert result["frames"] == [1, FRAMES] and result["frame_count"] == FRAMES
    assert result["fbx"] == str(out / "shot.fbx") and len(result["bones"]) == 16
    assert result["png"] == str(out / "shot_contact_sheet.png") and result["sheet_frames"] == [1, 14, 27, 40]
    assert result["saved"] == str(out / "animated.blend")
    assert set(result["seconds"]) == {"open", "synthesize", "export", "render", "save", "metrics", "total"}
    json.dumps(result)  # plain data: the child process sends it as JSON
    assert listing(out) == ["animated.blend", "shot.fbx", "shot_contact_sheet.png"]
    check_fbx(out / "shot.fbx")
    check_sheet(out / "shot_contact_sheet.png", 4, 4)
    # one line per step, the synthesis job's own progress among them
    assert lines[0] == f"hoi animate: open {blend}"
    assert any(line.startswith("HOI synthesize: [") for line in lines)
    assert sum(line.startswith("hoi animate: render: [") for line in lines) == 4
    assert lines[-1].startswith("hoi animate: shot.blend done in ")
    # the saved copy: the new action, and its model found from its own folder
    bpy.ops.wm.open_mainfile(filepath=str(out / "animated.blend"))
    assert "HOI_Camera Body_1" in bpy.data.actions
    obj = bpy.data.objects["Camera Body"]
    assert obj["hoi_model"] == "//../camera.hoimodel"
    assert os.path.samefile(bpy.path.abspath(obj["hoi_model"]), tmp_path / "camera.hoimodel")
    # the open file stays the saved copy's path, never the input's: the input is still untouched
    assert file_state(blend) == before


def test_animate_shot_measures_every_frame(addon, model_file, tmp_path):
    """--metrics: per-frame penetration, contacts and joint steps, as core.shotmetrics measures the
    Action read back against the scene's own object mesh; the JSON lists every frame."""
    from hoi_animator.core.graspmetrics import ObjectSurface
    from hoi_animator.core.objects import make_object
    from hoi_animator.core.shotmetrics import shot_metrics
    from hoi_animator.hoi_addon.actions import read_pose_action
    from hoi_animator.hoi_addon.rig import anatomy_of
    from hoi_animator.hoi_addon.scene_input import find_pairing, read_object_animation
    from hoi_animator.hoi_addon.shots import animate_shot

    blend = save_scene(tmp_path, model_file)
    out = tmp_path / "out"
    out.mkdir()
    result = animate_shot(blend, metrics_dir=out, progress=lambda line: None)
    assert listing(out) == ["shot_metrics.json", "shot_metrics.png"]
    data = json.loads((out / "shot_metrics.json").read_text())
    assert data["format"] == "hoi.shot-metrics" and data["summary"]["frames"] == FRAMES
    assert len(data["per_frame"]["penetration_mm"]) == FRAMES
    assert len(data["per_frame"]["joint_step_deg"]) == FRAMES - 1
    assert result["metrics"] == data["summary"]
    with Image.open(out / "shot_metrics.png") as image:
        assert image.size[0] > 400
    # the same numbers from the camera's own analytic mesh (core.objects), not the scene's copy
    scene = bpy.context.scene
    rig, obj = find_pairing(scene)
    animation, _ = read_object_animation(scene, obj, 1, FRAMES)
    pose = read_pose_action(rig, frames=range(1, FRAMES + 1))
    palm_object = np.linalg.inv(animation.object_pose) @ np.array(rig.matrix_world) @ pose.palm
    vertices, faces, _ = make_object("camera").mesh()
    truth = shot_metrics(anatomy_of(rig), palm_object, pose.angles, ObjectSurface(vertices, faces, "camera"))
    np.testing.assert_allclose(data["per_frame"]["penetration_mm"], truth.penetration_mm, atol=0.01)


@pytest.mark.parametrize("case", ["missing", "not a blend", "no hand", "no model", "model file missing",
                                  "export folder", "save is input", "bad engine"])
def test_animate_shot_refuses_bad_input(addon, model_file, tmp_path, case):
    from hoi_animator.core.errors import HoiError
    from hoi_animator.hoi_addon.shots import animate_shot

    model = {"no model": None, "model file missing": "//nowhere.hoimodel"}.get(case, "//camera.hoimodel")
    blend = save_scene(tmp_path, model_file, hand=case != "no hand", model=model)
    kwargs = {"export": tmp_path / "shot.fbx", "render_dir": tmp_path, "engine": "workbench", "frames": 2}
    match = {
        "missing": r"nowhere\.blend: no such \.blend file",
        "not a blend": r"junk\.blend: Blender cannot open it as a \.blend file",
        "no hand": r"shot\.blend: the scene has no HOI hand: add one with Add > HOI Hand",
        "no model": r"shot\.blend: no object has a 'hoi_model' custom property",
        "model file missing": r"shot\.blend: object 'Camera Body': its 'hoi_model' '//nowhere\.hoimodel' .* "
                              r"does not exist; train the object",
        "export folder": r"missing/shot\.fbx: the folder .*missing does not exist",
        "save is input": r"shot\.blend: the saved scene would overwrite the input .*shot\.blend",
        "bad engine": r"unknown render engine 'eevee'",
    }[case]
    if case == "missing":
        blend = tmp_path / "nowhere.blend"
    elif case == "not a blend":
        blend = tmp_path / "junk.blend"
        blend.write_text("not a blend file")
    elif case == "export folder":
        kwargs["export"] = tmp_path / "missing" / "shot.fbx"
    elif case == "save is input":
        kwargs["save"] = blend
    elif case == "bad engine":
        kwargs["engine"] = "eevee"
    files = listing(tmp_path)
    before = file_state(blend) if blend.exists() else None
    with pytest.raises(HoiError, match=match):
        animate_shot(blend, progress=lambda line: None, **kwargs)
    assert listing(tmp_path) == files  # no output left behind
    if before is not None:
        assert file_state(blend) == before


def test_a_failed_render_removes_the_fbx_already_written(addon, model_file, tmp_path, monkeypatch):
    from hoi_animator.core.errors import SceneError
    from hoi_animator.hoi_addon import contact_sheet
    from hoi_animator.hoi_addon.shots import animate_shot

    blend = save_scene(tmp_path, model_file)

    def failing(*args, **kwargs):
        raise SceneError("rendering failed on purpose")

    monkeypatch.setattr(contact_sheet, "render_contact_sheet", failing)
    files = listing(tmp_path)
    with pytest.raises(SceneError, match=r"shot\.blend: rendering failed on purpose"):
        animate_shot(blend, export=tmp_path / "out.fbx", render_dir=tmp_path, progress=lambda line: None)
    assert listing(tmp_path) == files


# -- the command end to end (child processes) ---------------------------------------------------------------------
def hoi(*args, env=None):
    command = [str(LAUNCHER)] if LAUNCHER.exists() else [sys.executable, "-m", "core.cli"]
    return subprocess.run(command + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True, env=env,
                          timeout=300)


def test_hoi_animate_end_to_end(addon, model_file, tmp_path):
    blend = save_scene(tmp_path, model_file)
    before = file_state(blend)
    out = tmp_path / "out"
    out.mkdir()
    result = hoi("animate", blend, "--export", out / "shot.fbx", "--render", out, "--engine", "workbench",
                 "--frames", 4, "--tile", "160x120", "--save", out / "animated.blend")
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""  # Blender's own output stays in the child's log
    lines = result.stdout.splitlines()
    assert lines[0] == f"hoi animate: open {blend}"
    assert any(line.startswith("HOI synthesize: [") for line in lines)
    assert sum(line.startswith("hoi animate: render: [") for line in lines) == 4
    assert "shot.blend: action 'HOI_Camera Body_1' on 'HOI Hand.R' for 'Camera Body', frames 1-40 (40)" in \
        result.stdout
    assert file_state(blend) == before
    assert listing(out) == ["animated.blend", "shot.fbx", "shot_contact_sheet.png"]
    check_fbx(out / "shot.fbx")
    check_sheet(out / "shot_contact_sheet.png", 4, 4)


def test_hoi_animate_several_scenes_into_folders(addon, model_file, tmp_path):
    first = save_scene(tmp_path, model_file, name="first.blend")
    second = save_scene(tmp_path, model_file, name="second.blend", hand=False)
    out = tmp_path / "out"
    out.mkdir()
    result = hoi("animate", first, second, "--export", out, "--json", "-q")
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        "hoi animate: error: second.blend: the scene has no HOI hand: add one with Add > HOI Hand",
        "hoi animate: 1 of 2 scenes failed"]
    (done,) = json.loads(result.stdout)
    assert done["fbx"] == str(out / "first.fbx") and done["action"] == "HOI_Camera Body_1"
    assert listing(out) == ["first.fbx"]


@pytest.mark.parametrize("case", ["no hand", "no model", "export folder", "save is input"])
def test_hoi_animate_bad_input_one_line_status_2(addon, model_file, tmp_path, case):
    blend = save_scene(tmp_path, model_file, hand=case != "no hand",
                       model=None if case == "no model" else "//camera.hoimodel")
    args = {"no hand": ["--export", tmp_path / "x.fbx"], "no model": ["--render", tmp_path],
            "export folder": ["--export", tmp_path / "missing" / "x.fbx"], "save is input": ["--save", blend]}[case]
    message = {"no hand": "shot.blend: the scene has no HOI hand: add one with Add > HOI Hand",
               "no model": "shot.blend: no object has a 'hoi_model' custom property (its trained model)",
               "export folder": f"{tmp_path / 'missing' / 'x.fbx'}: the folder {tmp_path / 'missing'} does not exist",
               "save is input": "the saved scene would overwrite the input"}[case]
    files, before = listing(tmp_path), file_state(blend)
    result = hoi("animate", blend, *args)
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith("hoi animate: error: ") and message in line, line
    assert listing(tmp_path) == files and file_state(blend) == before


def test_hoi_animate_crash_is_status_1_with_the_traceback(addon, tmp_path):
    from hoi_animator.core.cli_animate import run_child

    blend = tmp_path / "any.blend"
    blend.write_text("never opened")
    status, report = run_child({"blend_path": str(blend), "no_such_option": 1})
    assert status == 1
    assert "Traceback" in report and "no_such_option" in report


def test_a_shot_saved_in_edit_mode_is_synthesized_in_object_mode(addon, model_file, tmp_path):
    from hoi_animator.hoi_addon.shots import animate_shot

    bpy.ops.wm.read_homefile(use_empty=True)
    (tmp_path / "camera.hoimodel").write_bytes(Path(model_file).read_bytes())
    _, obj = build_scene()
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    blend = tmp_path / "edit.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    before = file_state(blend)
    result = animate_shot(blend, progress=lambda line: None)
    assert result["action"] == "HOI_Camera Body_1" and bpy.context.mode == "OBJECT"
    assert file_state(blend) == before


def test_animate_shot_prints_its_progress_by_default(addon, model_file, tmp_path, capsys):
    """Without a progress callable the lines go to the caller's stdout (also the synthesis job's own,
    which are read through a redirected stdout)."""
    from hoi_animator.hoi_addon.shots import animate_shot

    blend = save_scene(tmp_path, model_file)
    animate_shot(blend)
    out = capsys.readouterr().out
    assert f"hoi animate: open {blend}" in out and "HOI synthesize: [" in out
