"""Per-object training (core.animation, thesis 6.2) on the committed sample recordings, whose
scripts (core.scenarios) know the truth: the camera's press and lens midpoints, the phone's
thumb push, the cup's grasp and lift."""

from pathlib import Path

import numpy as np
import pytest

from core.animation import (MODEL_FORMAT, MODEL_VERSION, TrainedObject, demonstration_from_scenario,
                            plot_state_poses, plot_training, source_from_file, train_object)
from core.errors import FileFormatError, InvalidInputError
from core.handmodel import SEGMENT_NAMES
from core.scenarios import CAMERA_DELAY_FRAMES, CAMERA_LENS_FRAMES, make_scenario
from core.transforms import invert_transform

ROOT = Path(__file__).resolve().parents[2]
REC = ROOT / "sample_scenes" / "recordings"
SEG = {n: i for i, n in enumerate(SEGMENT_NAMES)}


@pytest.fixture(scope="module")
def camera_model():
    return train_object([REC / "camera.mcap"])          # with scans: the distance matrix is plotted


@pytest.fixture(scope="module")
def phone_model():
    return train_object([REC / "phone.mcap"], scans=False)


@pytest.fixture(scope="module")
def cup_model():
    return train_object([REC / "cup.mcap"])


def _frame(model, t, seconds):
    """Recording frame of a time relative to transition t's midpoint."""
    midpoint = float(t.source.rsplit(":", 1)[1])
    return midpoint + seconds * model.fps


# ------------------------------------------------------------------------------------
# the camera: the press comes before the lens moves (figures 6.5, 6.6)
def test_camera_states_and_the_learned_delay(camera_model):
    m = camera_model
    truth = make_scenario("camera", frames=150)
    travel = truth.articulation["lens"].max()
    assert m.articulation_names == ["lens"] and len(m.states) == 2
    closed, out = m.states
    assert abs(closed.articulation["lens"]) < 0.1 * travel and abs(out.articulation["lens"] - travel) < 0.1 * travel
    assert closed.moving is None and out.moving is None
    assert m.state_for({"lens": 0.001}, None) == 0 and m.state_for({"lens": 0.9 * travel}, None) == 1
    assert [(t.before, t.after, t.kind) for t in m.transitions] == [(0, 1, "articulation"), (1, 0, "articulation")]
    for t, press, mid in zip(m.transitions, truth.events["press"], truth.events["lens_mid"]):
        assert abs(float(t.source.rsplit(":", 1)[1]) - mid) < 1.0          # the object midpoint
        assert t.hand_start_s < 0 and t.hand_end_s > 0                      # flex before, rise after
        assert len(t.hand_intervals_s) == 2                                 # flex, then rise
        pressed = t.hand_intervals_s[0, 1]                                  # the press ends the flex
        assert pressed < -0.5 * t.object_duration_s                         # before the lens moves
        # the script: the lens starts CAMERA_DELAY_FRAMES after the press, its mid half its travel later
        expected = -(CAMERA_DELAY_FRAMES + 0.5 * CAMERA_LENS_FRAMES) / m.fps
        assert abs(pressed - expected) <= 1.0 / m.fps
        assert abs((press - mid) / m.fps - pressed) <= 1.0 / m.fps
        # start / end: the last frame within 10 % of the old extreme, the first within 10 % of the new one
        assert 0.5 * CAMERA_LENS_FRAMES / m.fps < t.object_duration_s <= (CAMERA_LENS_FRAMES + 1) / m.fps


def test_camera_replay_is_the_observed_hand_in_object_coordinates(camera_model):
    m = camera_model
    truth = make_scenario("camera", frames=150)
    t = m.transitions[0]
    mid = float(t.source.rsplit(":", 1)[1])
    first = int(round(mid + t.replay_first_s * m.fps))
    assert t.replay_first_s <= t.hand_start_s < t.replay_first_s + 1.0 / m.fps
    count = len(t.replay_angles)
    assert count == len(t.replay_palm)
    assert abs(count - ((t.hand_end_s - t.hand_start_s) * m.fps + 1)) <= 2
    want = truth.hand.angles[first:first + count]
    assert np.abs(t.replay_angles - want).max() < np.radians(0.5)
    palm_obj = invert_transform(truth.object_pose[first:first + count]) @ truth.hand.palm[first:first + count]
    assert np.abs(t.replay_palm[:, :3, 3] - palm_obj[:, :3, 3]).max() < 0.001
    # the state's prior: the observed segments in object coordinates, one sample per frame of the state
    s = m.states[0]
    assert len(s.prior.samples) == s.frames
    assert np.linalg.norm(s.prior.samples[:, 0, :3, 3] - s.palm[:3, 3], axis=1).max() < 0.003
    assert len(s.prior.contacts[SEG["index_dp"]]) > 0                      # on the button


# ------------------------------------------------------------------------------------
# the phone: closed / open, the thumb push
def test_phone_lid_and_the_thumb_push(phone_model):
    m = phone_model
    truth = make_scenario("phone", frames=240)
    lid = truth.articulation["lid"]
    assert [s.name.split("=")[0] for s in m.states] == ["lid", "lid"]
    assert abs(m.states[0].articulation["lid"] - lid.min()) < 0.1 * np.ptp(lid)
    assert abs(m.states[1].articulation["lid"] - lid.max()) < 0.1 * np.ptp(lid)
    opening = m.transition(0, 1)
    assert opening is not None and m.transition(1, 0) is not None and m.transition(0, 0) is None
    push0, push1 = truth.events["push"]
    start, end = _frame(m, opening, opening.hand_start_s), _frame(m, opening, opening.hand_end_s)
    assert start < push0 and push1 < end                                    # the push is in the hand transition
    pieces = [(_frame(m, opening, a), _frame(m, opening, b)) for a, b in opening.hand_intervals_s]
    assert any(abs(a - push0) <= 2 and abs(b - push1) <= 2 for a, b in pieces), pieces
    assert len(m.states[0].prior.contacts[SEG["thumb_dp"]]) > 0
    with pytest.raises(InvalidInputError, match="no value for articulation lid"):
        m.state_for({"lens": 0.0}, None)


# ------------------------------------------------------------------------------------
# the cup: still / moving; the grasp closes before the cup moves
def test_cup_grasp_closes_before_the_lift(cup_model):
    m = cup_model
    truth = make_scenario("cup", frames=180)
    assert [s.name for s in m.states] == ["still", "moving"] and [s.moving for s in m.states] == [False, True]
    assert m.articulation_names == [] and m.state_for(None, True) == 1 and m.state_for({}, False) == 0
    lift, put = m.transition(0, 1), m.transition(1, 0)
    assert lift.kind == put.kind == "motion"
    grasp0, grasp1 = truth.events["grasp"]
    lifted0, lifted1 = truth.events["lifted"]
    assert lift.hand_end_s < 0 and abs(_frame(m, lift, lift.hand_end_s) - grasp0) <= 1.0
    assert _frame(m, lift, 0.0) < lifted0 + 1
    assert put.hand_start_s > 0 and abs(_frame(m, put, put.hand_start_s) - grasp1) <= 1.0
    # moving: the hand holds the cup, its palm is fixed in the cup's frame
    moving = m.states[1]
    spread = np.linalg.norm(moving.prior.samples[:, 0, :3, 3] - moving.palm[:3, 3], axis=1).max()
    assert spread < 0.002
    with pytest.raises(InvalidInputError, match="is rigid"):
        m.state_for(None, None)


def test_pestle_from_a_single_frame():
    """Figure 6.10: the pestle is learned from one observed frame: one state, no transitions."""
    scenario = make_scenario("pestle")
    demo = demonstration_from_scenario(scenario, frames=(30, 31))
    m = train_object([demo], single_state=True)
    assert len(m.states) == 1 and m.transitions == [] and m.state_for({}, None) == 0
    with pytest.raises(InvalidInputError, match="only 1 frames, too few to find a state change"):
        train_object([demo])
    assert len(m.states[0].prior.samples) == 1
    want = invert_transform(scenario.object_pose[30]) @ scenario.hand.palm[30]
    assert np.allclose(m.states[0].palm, want, atol=1e-9)
    assert np.allclose(m.states[0].mean_angles, scenario.hand.angles[30])


def test_a_rigid_object_that_never_moves_teaches_no_transition():
    with pytest.raises(InvalidInputError, match="no state change found: the object never moves"):
        train_object([REC / "cup.mcap"], frames=(0, 40))
    m = train_object([REC / "cup.mcap"], frames=(0, 40), single_state=True)
    assert [s.name for s in m.states] == ["single"]


# ------------------------------------------------------------------------------------
# several demonstrations, files
def test_two_demonstrations_pool_the_priors(cup_model):
    m = train_object([REC / "cup.mcap", REC / "cup.mcap"])
    assert len(m.sources) == 2
    for one, two in zip(cup_model.states, m.states):
        assert len(two.prior.samples) == 2 * len(one.prior.samples) and two.frames == 2 * one.frames
        assert np.isclose(two.prior.weights.sum(), 1.0)
    lift = m.transition(0, 1)
    assert lift.observed_offsets_s.shape == (2, 2)
    assert np.isclose(lift.hand_start_s, cup_model.transition(0, 1).hand_start_s)


def test_save_and_load_round_trip(tmp_path, camera_model):
    path = tmp_path / "camera.hoimodel"
    camera_model.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["camera.hoimodel"]      # no temporary left
    back = TrainedObject.load(path)
    assert back.name == camera_model.name and back.sources == camera_model.sources
    assert back.articulation_names == ["lens"] and back.fps == camera_model.fps
    assert np.array_equal(back.mesh_vertices, camera_model.mesh_vertices)
    assert np.array_equal(back.mesh_faces, camera_model.mesh_faces)
    # the anatomy as anatomy JSON (nanometre rounding of core.anatomy)
    assert np.allclose(back.anatomy.rest_keypoints, camera_model.anatomy.rest_keypoints, atol=1e-8)
    for a, b in zip(camera_model.states, back.states):
        assert (a.name, a.articulation, a.moving, a.frames) == (b.name, b.articulation, b.moving, b.frames)
        assert np.array_equal(a.mean_angles, b.mean_angles) and np.array_equal(a.palm, b.palm)
        assert np.array_equal(a.prior.samples, b.prior.samples) and np.array_equal(a.prior.sigma, b.prior.sigma)
        assert np.allclose(a.prior.log_density("index_dp", a.prior.samples[:5, SEG["index_dp"]]),
                           b.prior.log_density("index_dp", a.prior.samples[:5, SEG["index_dp"]]))
    for a, b in zip(camera_model.transitions, back.transitions):
        assert (a.before, a.after, a.kind, a.hand_start_s, a.hand_end_s, a.replay_first_s) == \
               (b.before, b.after, b.kind, b.hand_start_s, b.hand_end_s, b.replay_first_s)
        assert np.array_equal(a.replay_angles, b.replay_angles) and np.array_equal(a.replay_palm, b.replay_palm)
        assert np.array_equal(a.hand_intervals_s, b.hand_intervals_s)
    # a model read back has no training run: only its states' poses (figure 6.9) are plotted
    assert sorted(p.name for p in plot_training(back, tmp_path / "plots")) == [
        "camera_state0_poses.png", "camera_state1_poses.png"]


def test_a_model_names_its_recordings_relative_to_itself_and_moves_with_them(tmp_path, camera_model):
    import dataclasses
    import json
    import shutil

    project = tmp_path / "shot"
    (project / "recordings").mkdir(parents=True)
    (project / "models").mkdir()
    recording = project / "recordings" / "camera.mcap"
    shutil.copyfile(REC / "camera.mcap", recording)
    dataclasses.replace(camera_model, sources=[str(recording), "scenario:camera"]).save(
        project / "models" / "camera.hoimodel")
    with np.load(project / "models" / "camera.hoimodel") as data:
        header = json.loads(str(data["header"]))
    assert header["sources"] == ["../recordings/camera.mcap", "scenario:camera"]
    assert list(header["source_digests"]) == ["../recordings/camera.mcap"]  # a scenario is no file
    # the folder moved (another checkout): its model finds its recording where it now is
    moved = shutil.move(str(project), str(tmp_path / "elsewhere"))
    back = TrainedObject.load(Path(moved) / "models" / "camera.hoimodel")
    assert back.sources == [str(Path(moved) / "recordings" / "camera.mcap"), "scenario:camera"]
    # a model of before (absolute paths) reads as it was written
    assert source_from_file("/data/takes/cup.mcap", tmp_path) == "/data/takes/cup.mcap"


def test_load_refuses_other_files(tmp_path):
    other = tmp_path / "prior.hoimodel"
    np.savez(open(other, "wb"), format=np.array("hoi.prior"), format_version=np.array(1))
    with pytest.raises(FileFormatError, match=r"prior.hoimodel: format 'hoi.prior' version 1, expected "
                                              r"'hoi.objectmodel' version 1"):
        TrainedObject.load(other)
    newer = tmp_path / "newer.hoimodel"
    np.savez(open(newer, "wb"), format=np.array(MODEL_FORMAT), format_version=np.array(MODEL_VERSION + 1))
    with pytest.raises(FileFormatError, match="newer.hoimodel: .* version 2.*train the object again"):
        TrainedObject.load(newer)
    junk = tmp_path / "junk.hoimodel"
    junk.write_bytes(b"not a zip")
    with pytest.raises(FileFormatError, match="junk.hoimodel: not an object model"):
        TrainedObject.load(junk)
    broken = tmp_path / "broken.hoimodel"
    np.savez(open(broken, "wb"), format=np.array(MODEL_FORMAT), format_version=np.array(MODEL_VERSION),
             header=np.array("{}"))
    with pytest.raises(FileFormatError, match="broken.hoimodel: corrupt object model"):
        TrainedObject.load(broken)
    with pytest.raises(FileFormatError, match="object model not found"):
        TrainedObject.load(tmp_path / "missing.hoimodel")


def test_plots(tmp_path, camera_model, cup_model):
    cam = plot_training(camera_model, tmp_path / "camera")
    assert sorted(p.name for p in cam) == ["camera_column_std.png", "camera_distance_matrix.png",
                                          "camera_hand_states.png", "camera_state0_poses.png",
                                          "camera_state1_poses.png"]
    cup = plot_training(cup_model, tmp_path / "cup")                          # no scans: no distance matrix
    assert sorted(p.name for p in cup) == ["cup_hand_states.png", "cup_object_speed.png",
                                          "cup_state0_poses.png", "cup_state1_poses.png"]
    with pytest.raises(InvalidInputError, match="has states 0..1"):
        plot_state_poses(cup_model, 2, tmp_path / "x.png")
    with pytest.raises(InvalidInputError, match="does not exist; create it first"):
        plot_training(cup_model, tmp_path / "no" / "such")
    for p in cam + cup:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000


# ------------------------------------------------------------------------------------
# hand and object from two recordings; bad inputs; the command line
def test_hand_and_object_from_two_recordings(tmp_path, cup_model):
    from core.jobs import run
    from core.prior import recording_anatomy
    from core.recording import ANATOMY_ATTACHMENT, ANATOMY_MEDIA_TYPE, open_recording, write_derived

    with open_recording(REC / "cup.mcap") as rec:
        frames = list(rec.iter_frames())
    segments = np.stack([f.hand_segments for f in frames])
    poses = np.stack([f.object_pose for f in frames])
    hand_only, object_only = tmp_path / "hand.mcap", tmp_path / "object.mcap"
    with open_recording(REC / "cup.mcap") as rec:
        mesh = rec.object_mesh()
        anatomy = recording_anatomy(rec, frames[0].hand_keypoints)
    run(write_derived(REC / "cup.mcap", hand_only, lambda i: {"hand_segments": segments[i]}, len(frames),
                      keep_color=False, attachments=[(ANATOMY_ATTACHMENT, ANATOMY_MEDIA_TYPE,
                                                     anatomy.to_json().encode())]))
    run(write_derived(REC / "cup.mcap", object_only, lambda i: {"object_pose": poses[i]}, len(frames),
                      keep_color=False, mesh=mesh))
    with pytest.raises(InvalidInputError, match=r"no /object/pose; track the object with 'hoi track-object"):
        train_object([hand_only])
    with pytest.raises(InvalidInputError, match=r"no /hand/segments; track the hand first: 'hoi track"):
        train_object([object_only])
    with pytest.raises(InvalidInputError, match="1 object recordings for 2 hand recordings"):
        train_object([hand_only, hand_only], object_paths=[object_only])
    m = train_object([hand_only], object_paths=[object_only])
    assert [s.name for s in m.states] == ["still", "moving"]
    assert np.isclose(m.transition(0, 1).hand_end_s, cup_model.transition(0, 1).hand_end_s, atol=1e-9)
    with pytest.raises(FileFormatError, match="missing.mcap: recording not found"):
        train_object([tmp_path / "missing.mcap"])


def test_cli_train(tmp_path, capsys):
    from core.cli import main

    out = tmp_path / "cup.hoimodel"
    assert main(["train", str(REC / "cup.mcap"), "-o", str(out), "--plots", str(tmp_path / "plots")]) == 0
    text = capsys.readouterr()
    assert "2 states (still, moving), 2 transitions" in text.out and "cup_hand_states.png" in text.out
    assert "hoi train:" in text.err                                             # progress
    assert [s.name for s in TrainedObject.load(out).states] == ["still", "moving"]
    assert main(["train", str(REC / "cup.mcap"), "-o", str(tmp_path / "cup.npz")]) == 2
    assert "choose a .hoimodel file name" in capsys.readouterr().err
    assert main(["train", str(REC / "fist.mcap"), "-o", str(out), "-q"]) == 2
    assert "hoi track-object" in capsys.readouterr().err
    assert main(["train", str(REC / "cup.mcap"), "--frames", "0:40", "-o", str(out), "-q"]) == 2
    assert "--single-state" in capsys.readouterr().err
    assert main(["train", str(REC / "cup.mcap"), "--object", str(REC / "cup.mcap"), "--object",
                 str(REC / "cup.mcap"), "-o", str(out), "-q"]) == 2
    assert "2 --object recordings for 1 hand recordings" in capsys.readouterr().err
    assert main(["train", str(REC / "cup.mcap"), "-o", str(tmp_path / "nope" / "m.hoimodel")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_scenario_demonstrations_agree_with_the_recording(cup_model):
    """The ground truth of the cup script (no rendering) gives the recording's timing."""
    m = train_object([demonstration_from_scenario(make_scenario("cup", frames=180))])
    assert [s.name for s in m.states] == ["still", "moving"]
    for t in cup_model.transitions:
        u = m.transition(t.before, t.after)
        assert abs(u.hand_start_s - t.hand_start_s) < 0.5 / m.fps and abs(u.hand_end_s - t.hand_end_s) < 0.5 / m.fps
    with pytest.raises(InvalidInputError, match="disagree on the object's states"):
        train_object([demonstration_from_scenario(make_scenario("camera", frames=150)),
                      demonstration_from_scenario(make_scenario("cup", frames=180))])
    with pytest.raises(InvalidInputError, match="its object mesh differs"):
        train_object([demonstration_from_scenario(make_scenario("cup", frames=180)),
                      demonstration_from_scenario(make_scenario("cup", cup="cup_medium", frames=180))])


def test_a_frame_range_keeps_the_recordings_frame_numbers(cup_model):
    m = train_object([REC / "cup.mcap"], frames=(60, 150))
    for t in m.transitions:
        full = cup_model.transition(t.before, t.after)
        assert t.source == full.source                                    # "cup:78.0", "cup:132.0"
    lift = m.transition(0, 1)
    assert np.isclose(lift.hand_end_s, cup_model.transition(0, 1).hand_end_s, atol=0.2 / m.fps)
    assert np.isclose(lift.replay_first_s, (60 - 78.0) / m.fps)              # the range's first frame
    with pytest.raises(InvalidInputError, match="expected 0 <= start < stop"):
        train_object([REC / "cup.mcap"], frames=(50, 40))
