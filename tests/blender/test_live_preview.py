"""The live preview (issue #7, hoi_addon.live_preview): with scene.hoi.live_preview on, an edit of
the object's keys re-synthesizes the hand on the next frame change into one preview Action.

The scene is the committed ``sample_scenes/cup_pour.blend`` copied to tmp_path (its hoi_model
made absolute); the cup is held from frame 60 to 152, so a key moved there moves the hand with it.
"""

import os
import shutil
from pathlib import Path

import bpy
import numpy as np
import pytest

pytestmark = pytest.mark.blender

SAMPLES = Path(__file__).resolve().parents[2] / "sample_scenes"
HELD_KEY = 80          # frame of a location key while the cup is held (the z key goes 0 -> 0.1 m there)


@pytest.fixture
def cup(addon, tmp_path):
    blend = tmp_path / "cup_pour.blend"
    shutil.copyfile(SAMPLES / "cup_pour.blend", blend)
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    obj = scene.objects["Cup"]
    obj["hoi_model"] = str(SAMPLES / "models" / os.path.basename(obj["hoi_model"]))
    rig = next(o for o in scene.objects if o.get("hoi_hand"))
    yield scene, rig, obj
    scene.hoi.live_preview = False


def _z_key(obj, frame):
    from hoi_animator.hoi_addon.scene_state import _curves_of

    curve = next(fc for fc in _curves_of(obj) if fc.data_path == "location" and fc.array_index == 2)
    return next(k for k in curve.keyframe_points if int(round(k.co.x)) == frame)


def _raise(key, metres):
    for point in (key.co, key.handle_left, key.handle_right):
        point.y += metres


def _palm_world(rig):
    """(F, 3) the palm's world position on every frame of the rig's Action, metres."""
    from hoi_animator.hoi_addon.actions import read_pose_action

    scene = bpy.context.scene
    pose = read_pose_action(rig, frames=range(scene.frame_start, scene.frame_end + 1))
    return (np.array(rig.matrix_world) @ pose.palm)[:, :3, 3]


def _previews():
    return [a for a in bpy.data.actions if a.get("hoi_live_preview")]


def test_the_handler_is_persistent_and_removed_on_unregister(addon):
    from hoi_animator.hoi_addon import live_preview

    handlers = bpy.app.handlers.frame_change_post
    assert live_preview.on_frame_change in handlers
    assert hasattr(live_preview.on_frame_change, "_bpy_persistent")
    live_preview.unregister()
    try:
        assert live_preview.on_frame_change not in handlers
    finally:
        live_preview.register()
    assert handlers.count(live_preview.on_frame_change) == 1
    live_preview.register()                     # twice: still once
    assert handlers.count(live_preview.on_frame_change) == 1


def test_an_edited_key_resynthesizes_on_the_next_frame_change(cup):
    scene, rig, obj = cup
    assert rig.animation_data is None or rig.animation_data.action is None
    scene.hoi.live_preview = True
    scene.frame_set(2)
    preview = rig.animation_data.action
    assert preview.name == "HOI_Cup_preview" and preview.get("hoi_live_preview") == rig.name
    assert scene.hoi.live_preview_status.startswith("re-synthesized on frame 2")
    before = _palm_world(rig)

    _raise(_z_key(obj, HELD_KEY), 0.02)
    scene.frame_set(3)
    after = _palm_world(rig)
    assert rig.animation_data.action.name == "HOI_Cup_preview"
    assert len(_previews()) == 1                             # one preview Action, replaced
    frame = HELD_KEY - scene.frame_start
    # the held cup went 2 cm up at its key: so did the hand; far from the key nothing moved
    assert np.allclose(after[frame] - before[frame], (0.0, 0.0, 0.02), atol=1e-4)
    far = np.r_[0:40, 125:len(after)]
    assert np.abs(after[far] - before[far]).max() < 1e-6
    # what Synthesize Hand (without the avoidance) makes of the same scene
    assert bpy.ops.hoi.synthesize_hand(avoid_intersections=False) == {'FINISHED'}
    assert np.abs(_palm_world(rig) - after).max() < 1e-4


def test_disabled_nothing_happens(cup):
    scene, rig, obj = cup
    assert not scene.hoi.live_preview
    actions = sorted(a.name for a in bpy.data.actions)
    _raise(_z_key(obj, HELD_KEY), 0.02)
    scene.frame_set(5)
    assert sorted(a.name for a in bpy.data.actions) == actions
    assert rig.animation_data is None or rig.animation_data.action is None


def test_unchanged_keys_do_not_resynthesize(cup, monkeypatch):
    from hoi_animator.hoi_addon import live_preview

    scene, rig, obj = cup
    scene.hoi.live_preview = True
    scene.frame_set(2)
    preview = rig.animation_data.action
    calls = []
    original = live_preview._synthesize
    monkeypatch.setattr(live_preview, "_synthesize", lambda *a: calls.append(a) or original(*a))
    for frame in (3, 50, 120, 2):
        scene.frame_set(frame)
    assert calls == []
    assert rig.animation_data.action == preview
    _raise(_z_key(obj, HELD_KEY), 0.01)
    scene.frame_set(4)
    scene.frame_set(5)
    assert len(calls) == 1


def test_the_artists_actions_are_kept(cup):
    """The final Action of Synthesize Hand is never replaced while it is current; an edit makes a
    preview beside it (the artist's Action keeps a fake user); Synthesize Hand again is the final one."""
    scene, rig, obj = cup
    assert bpy.ops.hoi.synthesize_hand(avoid_intersections=False) == {'FINISHED'}
    final = rig.animation_data.action
    scene.hoi.live_preview = True
    scene.frame_set(10)
    assert rig.animation_data.action == final and not _previews()   # current: nothing to do
    _raise(_z_key(obj, HELD_KEY), 0.02)
    scene.frame_set(11)
    assert rig.animation_data.action.name == "HOI_Cup_preview"
    assert final.name in bpy.data.actions and final.use_fake_user
    assert bpy.ops.hoi.synthesize_hand(avoid_intersections=False) == {'FINISHED'}
    second = rig.animation_data.action
    assert second.name == "HOI_Cup_2" and not second.get("hoi_live_preview")
    scene.frame_set(12)
    assert rig.animation_data.action == second                       # made from these keys: kept
    assert len(_previews()) == 1


def test_a_failure_is_reported_once_and_turns_the_preview_off(cup, capsys):
    scene, rig, obj = cup
    scene.hoi.live_preview = True
    obj["hoi_model"] = str(SAMPLES / "models" / "no_such.hoimodel")
    scene.frame_set(7)                                 # must not raise
    assert not scene.hoi.live_preview
    assert "no_such.hoimodel" in scene.hoi.live_preview_status
    assert capsys.readouterr().out.count("HOI live preview turned off") == 1
    scene.frame_set(8)
    assert "HOI live preview" not in capsys.readouterr().out
    assert not _previews()


def test_no_pairing_is_not_an_error(fresh_file):
    scene = fresh_file.scene
    scene.hoi.live_preview = True
    try:
        scene.frame_set(3)
        assert scene.hoi.live_preview
        assert scene.hoi.live_preview_status.startswith("nothing to preview")
    finally:
        scene.hoi.live_preview = False


def test_reentry_is_ignored(cup, monkeypatch):
    """While the handler runs (its scene reader changes frames), a frame change does nothing."""
    from hoi_animator.hoi_addon import live_preview

    scene, rig, obj = cup
    scene.hoi.live_preview = True
    monkeypatch.setattr(live_preview, "_running", True)
    scene.frame_set(9)
    assert not _previews()


def test_a_failure_while_reading_puts_the_hands_action_back(cup):
    """The reader runs with the hand's Action taken off (a still hand is not re-skinned on every frame);
    a failure there leaves the Action on the hand as it was."""
    scene, rig, obj = cup
    assert bpy.ops.hoi.synthesize_hand(avoid_intersections=False) == {'FINISHED'}
    final, slot = rig.animation_data.action, rig.animation_data.action_slot
    empty = bpy.data.objects.new("Bad Contact", None)
    scene.collection.objects.link(empty)
    empty.parent = obj
    empty["hoi_segment"] = "elbow"                       # not a hand segment: the reader refuses it
    scene.hoi.live_preview = True
    scene.frame_set(6)
    assert not scene.hoi.live_preview and "'elbow'" in scene.hoi.live_preview_status
    assert rig.animation_data.action == final and rig.animation_data.action_slot == slot
    assert not _previews()
