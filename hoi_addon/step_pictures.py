"""The pictures of the workflow's steps, written where the sidebar offers them (issue #7).

Each scene-changing step that has a picture people look at writes it as a PNG when it finishes,
under the names ``hoi_addon.scene_state`` looks for (``docs/sidebar.md``):

* Track Hand: the frame error curve (thesis figure 4.10) when the recording carries the hand's
  keypoints on the tracked frames (a synthetic capture's ground truth), beside the .blend as
  ``<recording>_track_error.png``;
* Train Object: the training plots (thesis figures 6.4, 6.6, 6.9) in a ``plots`` folder beside
  the model: ``<demonstration>_distance_matrix.png``, ``_column_std.png`` (or
  ``_object_speed.png``), ``_hand_states.png`` and ``<object>_state<i>_poses.png``;
* Build Prior: where the prior puts the hand, ``<prior>_density.png`` beside the prior;
* Synthesize Hand: the shot's metrics of every frame (penetration, contact distances, joint
  steps; core.shotmetrics, measured as the last part of its job, with progress),
  ``<blend>_metrics.json`` and ``<blend>_metrics.png`` beside the .blend.

Pictures beside the .blend need a saved .blend (an unsaved one has no folder: nothing is written
and the step says so). A picture that cannot be written never undoes its step: the functions
raise, the operators report a warning and keep the step's result. PNGs are written atomically
(core.plots.save_png).
"""

from __future__ import annotations

import os

import bpy


def blend_folder() -> str | None:
    """The saved .blend's folder, or None for an unsaved file."""
    return os.path.dirname(bpy.data.filepath) if bpy.data.filepath else None


def write_tracking_error(anatomy, recording_path: str, result) -> str | None:
    """The frame error curve of a HandTrackResult against its recording's keypoints; the PNG's path,
    or None (no saved .blend, or no keypoints beyond the first frame to compare with)."""
    from ..core.handmetrics import THESIS_FIST_MM, errors_against_recording, plot_frame_errors

    folder = blend_folder()
    if folder is None or len(result) == 0:
        return None
    measured = errors_against_recording(anatomy, result.frames, result.segment_array(), recording_path)
    if measured is None:
        return None
    frames, errors = measured
    stem = os.path.splitext(os.path.basename(recording_path))[0]
    path = os.path.join(folder, f"{stem}_track_error.png")
    plot_frame_errors(errors, path, title=f"Frame error: {os.path.basename(recording_path)} "
                                          f"(mean {errors.mean() * 1e3:.2f} mm)",
                      frames=frames, reference_mm=THESIS_FIST_MM)
    return path


def write_training_plots(model, model_path: str) -> list:
    """The training plots of a just trained core.animation.TrainedObject into ``plots`` beside
    the model file; the paths written."""
    from ..core.animation import plot_training

    return [str(p) for p in plot_training(model, os.path.join(os.path.dirname(model_path), "plots"))]


def write_prior_density(prior, prior_path: str) -> str:
    """The prior's density picture beside the prior file; its path."""
    from ..core.report import plot_prior_density

    path = os.path.splitext(prior_path)[0] + "_density.png"
    plot_prior_density(prior, path)
    return path


def write_shot_metrics(metrics, first_frame: int, title: str) -> tuple[str, str] | None:
    """A shot's core.shotmetrics.ShotMetrics (measured by the synthesis's job, frame ``first_frame``
    first): (JSON path, PNG path) beside the .blend, or None for an unsaved .blend."""
    from ..core.shotmetrics import plot_shot_metrics, write_shot_metrics as write_json

    folder = blend_folder()
    if folder is None:
        return None
    stem = os.path.splitext(os.path.basename(bpy.data.filepath))[0]
    json_path = os.path.join(folder, f"{stem}_metrics.json")
    png_path = os.path.join(folder, f"{stem}_metrics.png")
    write_json(json_path, metrics, shot=stem)
    plot_shot_metrics(metrics, png_path, title=f"{stem}: {title}", first_frame=first_frame)
    return json_path, png_path


def report_pictures(operator, what: str, write, *args) -> None:
    """Run ``write(*args)`` after a step and report what it wrote (INFO) or why not (WARNING);
    never raises (a picture is not worth losing the step's result)."""
    try:
        written = write(*args)
    except Exception as exc:  # noqa: BLE001 - any failure of a picture is reported, not raised
        operator.report({'WARNING'}, f"{what} not written: {exc}")
        return
    if not written:
        return
    paths = [written] if isinstance(written, str) else list(written)
    operator.report({'INFO'}, f"{what}: {', '.join(paths)}")
