"""Benchmark: hand tracking with an object-dependent prior (thesis 5.5, 5.6.1, figures 5.10, 5.11).

Issue 5 asks: on an occluded cup sequence where tracking without the prior loses the middle
finger's distal phalanx (error > 10 mm), tracking with a prior from another person and another
cup keeps it under 3 mm; print and plot both error curves.

The sequences: the cup scenario (``core.scenarios``) on the big cup (the thesis's cup 1) with
person 2 (a large hand, as the thesis's person 2), blue, 320x240, default sensor noise, with the
cup scenario's occluder over the fingers in the handle at levels 1-3 (1: the middle finger's
distal phalanx, 2: both distal phalanges in the handle, 3: also their middle phalanges). Tracked
over the held frames (the script's ``events["grasp"]``, the thesis's figure 5.11 covers the lift),
initialised from the first of them. The priors come from the scripts' ground truth (no rendering):

* "another person, another cup": person 5 on the medium cup (the thesis's cup 3 and person 5),
  warped onto the big cup with the committed correspondences (core.warp) and retargeted to the
  tracked hand when tracking starts (core.prior);
* "another person, same cup" (informative): person 5 on the big cup.

Three references (informative, no goal), to read the goal by:

* nothing hidden (occlusion level 0), no prior: the tracker's own error on the seen phalanx on
  this grip, the best a prior can hope to keep a hidden one at;
* the tracked hand's own grip as the prior (person 2 on the big cup, the script that made the
  sequence): what the prior's machinery gives when the prior is right;
* the other persons' grips on the medium cup, warped (1, 3, 4, 6, 7; the thesis took person 5):
  how much the result depends on whose grip the prior holds.

Tracked with the tracker's defaults: while the prior acts, phi carries V2, the contact attraction V3
of the distal phalanges and the intersection term V4 (eq. 5.5, ``HandTrackSettings.contact_terms``),
V2 with every kernel at least ``HandTrackSettings.prior_min_sigma`` wide (a one-sequence
ground-truth prior has core.prior's 5 mm floor), and ``HandTrackSettings.prior_samples`` (128)
samples a segment on those frames instead of ``samples`` (64). The goal's row is run on the
sampling seeds SEEDS: at level 1, where the phalanx is lost without the prior, with the cross-cup
prior and without a prior at both N (64, the default; 128, the prior's frames' N).

The error of a segment is thesis 4.4.1's: the mean distance of its two end points from the
ground truth's.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import ROOT, bench_main  # noqa: E402

LEVELS = (1, 2, 3)
SEEDS = (0, 1, 2, 3, 4)
PERSON_TRACKED = 2
PERSON_PRIOR = 5
OTHER_PERSONS = (1, 3, 4, 6, 7)
LOST_MM = 10.0
GOAL_MM = 3.0
PLOT = ROOT / "docs" / "images" / "trackprior_middle_dp.png"


def _track(path, start, stop, prior, seed=0, samples=None):
    import numpy as np

    from core.handmetrics import keypoint_endpoints, segment_endpoints, segment_errors
    from core.handtracking import HandTrackSettings, track_recording
    from core.jobs import run
    from core.recording import open_recording

    settings = HandTrackSettings(seed=seed) if samples is None else HandTrackSettings(seed=seed, samples=samples)
    result = run(track_recording(path, settings, start=start, stop=stop, prior=prior))
    with open_recording(path) as recording:
        truth = np.array([recording.frame(i).hand_keypoints for i in range(start, stop)])
    ends = segment_endpoints(result.segment_array(), result.anatomy.segment_lengths)
    true_ends = keypoint_endpoints(truth)
    errors = segment_errors(ends, true_ends)
    # each end's own error (F, 16, 2): where along the finger a segment's error comes from
    end_errors = np.linalg.norm(ends - true_ends, axis=-1)
    return 1e3 * errors, result, 1e3 * end_errors


def run():
    import tempfile

    import numpy as np

    from core.handmodel import SEGMENT_NAMES
    from core.handtracking import HandTrackSettings
    from core.jobs import run as run_job
    from core.plots import pyplot
    from core.prior import build_prior, training_sequences
    from core.scenarios import make_scenario
    from core.synth import person_anatomy, synth_capture
    from core.warp import fit_from_files

    middle = SEGMENT_NAMES.index("middle_dp")
    meshes = ROOT / "sample_scenes" / "meshes"
    pairs = ROOT / "sample_scenes" / "correspondences" / "cup_medium_to_cup_big.json"
    medium_to_big = fit_from_files(meshes / "cup_medium.ply", meshes / "cup_big.ply", pairs)
    priors = {
        "person 5, cup_medium (warped)": build_prior(training_sequences("cup_medium", [PERSON_PRIOR])).warped(
            medium_to_big),
        "person 5, cup_big": build_prior(training_sequences("cup_big", [PERSON_PRIOR])),
    }
    start, end = make_scenario("cup", anatomy=person_anatomy(PERSON_TRACKED)).events["grasp"]
    stop = end + 1
    rows, notes, curves = [], [], {}
    ok = True             # every goal row met

    def capture(folder, level):
        path = Path(folder) / f"cup_occluded_{level}.mcap"
        run_job(synth_capture("cup", path, resolution=(320, 240), noise="default", occlusion_level=level,
                              person=PERSON_TRACKED, options={"cup": "cup_big", "color": "blue"}))
        return path

    def mean_max(errors):
        return f"{errors[:, middle].mean():.1f} / {errors[:, middle].max():.1f}"

    with tempfile.TemporaryDirectory() as folder:
        seen, _, _ = _track(capture(folder, 0), start, stop, None)
        curves[(0, "nothing hidden, no prior")] = seen[:, middle]
        rows.append(("occlusion level 0 (nothing hidden), no prior: middle_dp error (mean / max)",
                     "- (reference: the seen phalanx)",
                     f"{mean_max(seen)} mm, frame error {seen.mean():.1f} mm"))
        for level in LEVELS:
            path = capture(folder, level)
            plain, _, _ = _track(path, start, stop, None)
            curves[(level, "no prior")] = plain[:, middle]
            lost = plain[:, middle].max()
            # the goal is the for a sequence where tracking without the prior loses the
            # phalanx; at a level where it does not, the prior's rows are informative
            goal_applies = lost > LOST_MM
            rows.append((f"occlusion level {level}, no prior: middle_dp error (mean / max)",
                         f"- (the goal's sequence if lost: max > {LOST_MM:.0f} mm)",
                         f"{plain[:, middle].mean():.1f} / {lost:.1f} mm, frame error {plain.mean():.1f} mm "
                         f"({'lost' if lost > LOST_MM else 'NOT lost'})"))
            for name, prior in priors.items():
                errors, result, ends = _track(path, start, stop, prior)
                curves[(level, name)] = errors[:, middle]
                worst = errors[:, middle].max()
                cross = "cup_medium" in name and goal_applies
                goal = (f"max < {GOAL_MM:.0f} mm" if cross else "- (informative: not lost without a prior)"
                        if "cup_medium" in name else "- (informative)")
                verdict = (" (met)" if worst < GOAL_MM else " (MISSED)") if cross else ""
                ok = ok and (worst < GOAL_MM or not cross)
                rows.append((f"occlusion level {level}, prior {name}: middle_dp error (mean / max)", goal,
                             f"{errors[:, middle].mean():.1f} / {worst:.1f} mm, frame error {errors.mean():.1f} mm, "
                             f"palm {errors[:, 0].mean():.1f} mm, middle_dp's DIP end {ends[:, middle, 0].mean():.1f} "
                             f"and tip {ends[:, middle, 1].mean():.1f} mm, prior on {sum(result.prior_used)} of "
                             f"{len(result)} frames{verdict}"))
            if level != LEVELS[0]:
                continue
            # the sampling's seeds: the goal's row (the level that loses the phalanx) on more; without
            # a prior also at the N the prior's frames have (the same sampling, no prior)
            cross_name = next(name for name in priors if "cup_medium" in name)
            prior_n = HandTrackSettings().prior_samples
            lost_max, kept_max, lost_max_n = [lost], [curves[(level, cross_name)].max()], []
            for seed in SEEDS:
                if seed != SEEDS[0]:
                    lost_max.append(_track(path, start, stop, None, seed)[0][:, middle].max())
                    kept_max.append(_track(path, start, stop, priors[cross_name], seed)[0][:, middle].max())
                lost_max_n.append(_track(path, start, stop, None, seed, samples=prior_n)[0][:, middle].max())
            met = all(k < GOAL_MM for k in kept_max) and all(v > LOST_MM for v in lost_max_n)
            ok = ok and met
            rows.append((f"occlusion level {level}, seeds {' / '.join(map(str, SEEDS))}: middle_dp max without a prior "
                         f"(N {HandTrackSettings.samples}; N {prior_n}) and with the prior {cross_name}",
                         f"lost without (> {LOST_MM:.0f} mm), max < {GOAL_MM:.0f} mm with",
                         " / ".join(f"{v:.1f}" for v in lost_max) + f" mm without (N {HandTrackSettings.samples}); "
                         + " / ".join(f"{v:.1f}" for v in lost_max_n) + f" mm without (N {prior_n}); "
                         + " / ".join(f"{v:.1f}" for v in kept_max) + f" mm with{' (met)' if met else ' (MISSED)'}"))
            own = build_prior(training_sequences("cup_big", [PERSON_TRACKED]))
            errors, _, _ = _track(path, start, stop, own)
            rows.append((f"occlusion level {level}, prior person {PERSON_TRACKED} (the tracked hand's own grip), "
                         "cup_big: middle_dp error (mean / max)", "- (reference: the prior right)",
                         f"{mean_max(errors)} mm, frame error {errors.mean():.1f} mm, palm {errors[:, 0].mean():.1f} mm"))
            others = []
            for person in OTHER_PERSONS:
                prior = build_prior(training_sequences("cup_medium", [person])).warped(medium_to_big)
                errors, _, _ = _track(path, start, stop, prior)
                others.append(f"{mean_max(errors)} (palm {errors[:, 0].mean():.1f})")
            rows.append((f"occlusion level {level}, priors persons {' / '.join(map(str, OTHER_PERSONS))}, cup_medium "
                         "(warped): middle_dp error (mean / max)", "- (reference: whose grip)",
                         " ; ".join(others) + " mm"))
    plt = pyplot()
    fig, axes = plt.subplots(1, len(LEVELS), figsize=(4.2 * len(LEVELS), 3.4), sharey=True)
    frames = np.arange(start, stop)
    for ax, level in zip(axes, LEVELS):
        for (lv, name), curve in curves.items():
            if lv == level:
                ax.plot(frames, curve, label=name)
            elif lv == 0:
                ax.plot(frames, curve, label=name, color="grey", lw=0.8, ls=":")
        ax.axhline(GOAL_MM, color="grey", lw=0.8, ls="--")
        ax.set_title(f"occlusion level {level}")
        ax.set_xlabel("frame")
    axes[0].set_ylabel("middle_dp error (mm)")
    axes[0].legend(fontsize=7)
    fig.suptitle("Tracking the occluded middle finger with and without a prior (thesis figure 5.11)")
    fig.tight_layout()
    PLOT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(PLOT, dpi=110)
    plt.close(fig)
    notes.append(f"cup_big, person {PERSON_TRACKED}, blue, 320x240, default sensor noise, frames "
                 f"{start}-{end} (the held frames), N {HandTrackSettings.samples} ({HandTrackSettings.prior_samples} on the "
                 f"frames where the prior acts), {HandTrackSettings.levels} levels; priors from the scripts' ground truth "
                 f"(one sequence each; person {PERSON_PRIOR} unless named); curves: {PLOT.relative_to(ROOT)}")
    return {"title": "Tracking with the prior (thesis figures 5.10, 5.11)", "rows": rows, "notes": notes,
            "ok": bool(ok)}


if __name__ == "__main__":
    bench_main("trackprior", run)
