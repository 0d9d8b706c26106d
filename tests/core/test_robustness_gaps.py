"""Bad inputs of docs/robustness.md that had no test of their own: ``hoi eval``'s refusals."""

import numpy as np
import pytest

from core.errors import InvalidInputError
from core.handtracking import evaluate_track
from core.recording import CameraCalibration, RecordingWriter

W, H = 16, 12


def tiny(path, t0=1_000_000_000, keypoints=False, segments=False):
    """Two 16x12 frames, with the hand's keypoints and/or segments."""
    cal = CameraCalibration.from_intrinsics(15.0, 15.0, 7.5, 5.5, W, H)
    with RecordingWriter(path, cal) as writer:
        for i in range(2):
            hand = {}
            if keypoints:
                hand["hand_keypoints"] = np.random.default_rng(i).normal(0, 0.05, (21, 3)) + [0, 0, 0.5]
            if segments:
                hand["hand_segments"] = np.tile(np.eye(4), (16, 1, 1))
            writer.write_frame(t0 + i * 33_333_333, np.full((H, W), 0.8), **hand)
    return path


def test_hoi_eval_refusals_name_the_files(tmp_path):
    truth = tiny(tmp_path / "truth.mcap", keypoints=True)
    track = tiny(tmp_path / "track.mcap", keypoints=True, segments=True)
    elsewhere = tiny(tmp_path / "other.mcap", t0=5_000_000_000, segments=True)
    no_hand = tiny(tmp_path / "nohand.mcap")
    with pytest.raises(InvalidInputError, match=r"other\.mcap and .*truth\.mcap share no frame with a hand: "
                                                r"their timestamps do not match"):
        evaluate_track(elsewhere, truth)
    with pytest.raises(InvalidInputError, match=r"nohand\.mcap: has no /hand/segments; is it a result of hoi track"):
        evaluate_track(no_hand, truth)
    with pytest.raises(InvalidInputError, match=r"nohand\.mcap: has no /hand/keypoints"):
        evaluate_track(track, no_hand)
    assert len(evaluate_track(track, truth).frames) == 2     # the same files, paired, are evaluated
