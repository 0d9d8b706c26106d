"""The README's tutorial, run as a new user runs it (issue #7, "What it must show").

The code blocks of the README's section "Tutorial: the four sample scenes" that start with
``# tutorial step N`` are run in order in ONE fresh Python process with the bpy module (a Python
block is executed, a shell block run with bash), from a working folder that holds the repository's
``.venv`` and ``sample_scenes`` (its .blend files copied, the rest linked), so the tutorial's
relative paths and its outputs (``out/tutorial/``, the metrics Synthesize Hand writes beside a
.blend) land there and the repository is not touched (checked). After every step the process
writes what the scene and the folder hold; the tests below check each step's outputs against
what the tutorial says it makes. Nothing here is the tutorial's own code: change the README and
these checks run the new text.
"""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
SECTION = "## Tutorial: the four sample scenes"


def tutorial_steps() -> list[tuple[int, str, str]]:
    """[(step number, 'python' | 'sh', code)] of the README's tutorial, in order."""
    text = README.read_text()
    start = text.index(SECTION)
    end = text.find("\n## ", start + len(SECTION))
    section = text[start:end if end > 0 else None]
    steps = []
    for lang, code in re.findall(r"```(python|sh)\n(.*?)```", section, flags=re.S):
        first = code.splitlines()[0]
        match = re.match(r"# tutorial step (\d+)", first)
        if match:
            steps.append((int(match.group(1)), lang, code))
    return steps


# what the process records after each step: objects, actions, the files under out/, and for every
# HOI hand its Action's index-finger MCP flexion per frame and the shot's metrics
RUNNER = r'''
import json, subprocess, sys, traceback
from pathlib import Path
steps = json.loads(Path(sys.argv[1]).read_text())
out = []
namespace = {"__name__": "__tutorial__"}

def state():
    import bpy
    import numpy as np
    addon = sys.modules["hoi_animator"]
    from hoi_animator.core.handmodel import JOINT_NAMES
    from hoi_animator.hoi_addon.actions import read_pose_action
    from hoi_animator.hoi_addon.shots import measure_shot
    objects = {o.name: {"type": o.type, "parent": o.parent.name if o.parent else None,
                        "action": o.animation_data.action.name if o.animation_data and o.animation_data.action else None}
               for o in bpy.data.objects}
    actions = {a.name: {"fake_user": a.use_fake_user, "range": [float(v) for v in a.frame_range]} for a in bpy.data.actions}
    hands, takes = {}, {}
    for rig in bpy.data.objects:
        if rig.get("hoi_hand") and rig.animation_data and rig.animation_data.action:
            action = rig.animation_data.action
            start, end = (int(round(v)) for v in action.frame_range)
            obj = bpy.data.objects.get(rig.get("hoi_object", ""))
            metrics = measure_shot(bpy.context.scene, rig, obj, action)[0].summary() if obj else None
            hands[rig.name] = {"action": action.name, "start": start, "metrics": metrics}
            # every take of this object's hand: the index finger's MCP flexion per frame, degrees
            for take in bpy.data.actions:
                if take.name.startswith(f"HOI_{obj.name}_") if obj else False:
                    first, last = (int(round(v)) for v in take.frame_range)
                    pose = read_pose_action(rig, take, frames=range(first, last + 1))
                    takes[take.name] = np.degrees(pose.angles[:, JOINT_NAMES.index("index_mcp"), 0]).round(3).tolist()
    files = {str(p): p.stat().st_size for p in Path("out").rglob("*") if p.is_file()}
    return {"objects": objects, "actions": actions, "hands": hands, "takes": takes, "files": files,
            "frame_end": bpy.context.scene.frame_end}

for number, lang, code in steps:
    record = {"step": number}
    try:
        if lang == "python":
            exec(compile(code, f"README tutorial step {number}", "exec"), namespace)
        else:
            run = subprocess.run(["bash", "-c", code], capture_output=True, text=True)
            record["returncode"], record["stdout"], record["stderr"] = run.returncode, run.stdout[-4000:], run.stderr[-4000:]
        record.update(state())
    except BaseException:
        record["error"] = traceback.format_exc()
        out.append(record)
        break
    out.append(record)
Path(sys.argv[2]).write_text(json.dumps(out))
'''


@pytest.fixture(scope="module")
def tutorial(tmp_path_factory):
    """{step number: what the process recorded after it} of one run of the whole tutorial."""
    work = tmp_path_factory.mktemp("tutorial")
    # the scenes copied (what the steps write beside a .blend lands here), the rest linked
    scenes = work / "sample_scenes"
    scenes.mkdir()
    for entry in (ROOT / "sample_scenes").iterdir():
        if entry.suffix == ".blend":
            shutil.copyfile(entry, scenes / entry.name)
        elif not entry.name.endswith(".blend1") and entry.name != "__pycache__":
            (scenes / entry.name).symlink_to(entry)
    (work / ".venv").symlink_to(ROOT / ".venv")
    steps = tutorial_steps()
    (work / "steps.json").write_text(json.dumps(steps))
    (work / "runner.py").write_text(RUNNER)
    before = {p.name: p.stat().st_mtime_ns for p in (ROOT / "sample_scenes").iterdir()}
    env = dict(os.environ, PYTHONHASHSEED="0")
    run = subprocess.run([sys.executable, "runner.py", "steps.json", "state.json"], cwd=work, env=env,
                         capture_output=True, text=True, timeout=1200)
    assert run.returncode == 0, run.stderr[-3000:]
    records = json.loads((work / "state.json").read_text())
    failed = [r for r in records if "error" in r]
    assert not failed, failed[0]["error"]
    after = {p.name: p.stat().st_mtime_ns for p in (ROOT / "sample_scenes").iterdir()}
    assert after == before, "the tutorial wrote into the repository's sample_scenes/"
    return {r["step"]: r for r in records}, work


def test_the_tutorial_has_its_six_steps_in_order():
    numbers = [n for n, _, _ in tutorial_steps()]
    assert numbers == list(range(1, 7))


def test_step1_registers_the_add_on(tutorial):
    records, _ = tutorial
    assert 1 in records and "error" not in records[1]


def test_step2_cup_pour_writes_the_hand_fbx_and_a_new_blend(tutorial):
    from tests.blender.fbx_tools import info_counts

    records, work = tutorial
    step = records[2]
    hand = step["hands"]["HOI Hand.R"]
    assert hand["action"] == "HOI_Cup_1" and step["objects"]["HOI Hand.R"]["action"] == "HOI_Cup_1"
    assert len(step["takes"]["HOI_Cup_1"]) == 195
    assert hand["metrics"]["max_penetration_mm"] <= 2.0
    assert "out/tutorial/cup_pour_hand.fbx" in step["files"] and "out/tutorial/cup_pour_animated.blend" in step["files"]
    counts = info_counts(work / "out/tutorial/cup_pour_hand.fbx")
    assert counts["Bones"] == 16 and counts["Animations"] == 1


def test_step3_phone_dial_the_moved_press_is_dialled_and_the_first_take_kept(tutorial):
    records, work = tutorial
    step = records[3]
    assert step["objects"]["HOI Hand.R"]["action"] == "HOI_Phone_2"
    assert step["actions"]["HOI_Phone_1"]["fake_user"]                  # the first take is kept
    metrics = step["hands"]["HOI Hand.R"]["metrics"]
    # every press, the moved one (contact 3) too, within 2 mm of its empty; no penetration beyond 2 mm
    assert set(metrics["contacts"]) == {"0", "1", "2", "3", "4"}
    assert metrics["max_contact_mm"] <= 2.0 and metrics["max_penetration_mm"] <= 2.0
    assert step["files"].get("out/tutorial/phone_dial_hand.fbx", 0) > 0


def test_step4_camera_zoom_the_press_moves_with_the_retimed_lens(tutorial):
    records, _ = tutorial
    step = records[4]
    assert step["frame_end"] == 250 and step["hands"]["HOI Hand.R"]["action"] == "HOI_Camera_2"
    before, after = step["takes"]["HOI_Camera_1"], step["takes"]["HOI_Camera_2"]
    assert (len(before), len(after)) == (230, 250)

    def onset(flex):
        """The scene frame where the index finger's MCP first flexes by more than a degree."""
        return next(f for f in range(1, len(flex)) if abs(flex[f] - flex[0]) > 1.0) + 1

    # the press starts before the lens (frame 40 in the first take) by the learned delay, and moves
    # with the lens keys: 20 frames later (within a frame), as the tutorial says (18 -> 38)
    assert onset(before) < 40
    assert abs(onset(after) - onset(before) - 20) <= 1, (onset(before), onset(after))
    assert step["files"].get("out/tutorial/camera_zoom_hand.fbx", 0) > 0


def test_step5_and_6_mortar_pestle_and_the_batch(tutorial):
    records, work = tutorial
    assert records[5]["hands"]["HOI Hand.R"]["action"] == "HOI_Pestle_1"
    assert records[5]["files"].get("out/tutorial/mortar_pestle_hand.fbx", 0) > 0
    batch = records[6]
    assert batch["returncode"] == 0, batch["stderr"]
    for shot in ("mortar_pestle", "camera_zoom"):
        assert batch["files"].get(f"out/tutorial/{shot}_contact_sheet.png", 0) > 0
        metrics = json.loads((work / f"out/tutorial/{shot}_metrics.json").read_text())
        assert metrics["summary"]["max_penetration_mm"] <= 2.0
