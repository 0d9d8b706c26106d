"""Benchmark: the hand tracker's constraints and belief propagation per hierarchy level.

Issue 4 asks the whole tracker (sampling, observation, constraints, belief
propagation) for at most 0.5 s per frame at 320x240 with about 10 hierarchy
levels, aiming at 0.1 s; the thesis's C++/Cg tracker took 6.2 s per frame on
a GPU (4.4). This measures the part of one level that core.handbp does for
N samples per segment: the 15 compatibility matrices of thesis eqs. 4.5-4.7
(N x N each) and the two-pass sum-product, plus choosing the S' = 5 best
samples per segment (core.handsampling). The samples are the tracker's: the
default kernels around a random hand pose, so the angles spread over and
beyond the soft ranges as they do while tracking.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import bench_main, summary, timed  # noqa: E402

SAMPLE_COUNTS = (32, 64, 128, 256)
LEVELS = 15       # core.handtracking's default levels a frame
REPEATS = 15
FRAME_GOAL = 0.5   # seconds per frame, the whole tracker
FRAME_AIM = 0.1
TRACKER_SAMPLES = 64  # core.handtracking's default N


def run():
    from core.handtracking import HandTrackSettings
    from core.threads import blas_threads

    # the tracker's BLAS threads (HandTrackSettings.blas_threads): its products are small, and a
    # second OpenBLAS thread mostly spins
    with blas_threads(HandTrackSettings.blas_threads):
        return _run()


def _run():
    import statistics

    import numpy as np

    from core.anatomy import default_anatomy
    from core.handbp import belief_propagation, hand_log_compatibilities, max_product, stacked_log_compatibilities
    from core.handmodel import N_SEGMENTS, joint_limits_deg
    from core.handsampling import best_samples, default_ranges, sample_segments
    from core.kinematics import HandPose, forward_kinematics
    from core.transforms import make_transform

    rng = np.random.default_rng(4)
    anatomy = default_anatomy()
    limits = np.radians(joint_limits_deg())
    angles = rng.uniform(limits[..., 0], limits[..., 1])
    truth = forward_kinematics(anatomy, HandPose(make_transform(np.eye(3), [0.0, 0.0, 0.5]), angles))
    ranges = default_ranges(anatomy)

    ms = 1000.0
    rows, per_frame = [], {}
    for n in SAMPLE_COUNTS:
        samples = sample_segments(truth[:, None], ranges, n, rng)             # (16, n, 4, 4)
        log_phi = rng.uniform(-20.0, 0.0, (N_SEGMENTS, n))
        log_psi = stacked_log_compatibilities(anatomy, samples)

        def level():
            psi = stacked_log_compatibilities(anatomy, samples)
            belief = belief_propagation(log_phi, psi)
            return [best_samples(belief[s], samples[s]) for s in range(N_SEGMENTS)]

        compat = timed(REPEATS, lambda: stacked_log_compatibilities(anatomy, samples))
        one_by_one = timed(REPEATS, lambda: hand_log_compatibilities(anatomy, samples))
        listed_phi, listed_psi = list(log_phi), list(log_psi)
        bp_listed = timed(REPEATS, lambda: belief_propagation(listed_phi, listed_psi))
        bp = timed(REPEATS, lambda: belief_propagation(log_phi, log_psi))
        mp = timed(REPEATS, lambda: max_product(log_phi, log_psi))
        whole = timed(REPEATS, level)
        frame = statistics.median(whole) * LEVELS
        per_frame[n] = frame
        rows.append((f"N = {n}: 15 compatibility matrices ({n}x{n}), several edges a pass (the tracker's), one level", "-",
                     summary([t * ms for t in compat], "ms", 2)))
        rows.append((f"N = {n}: the same edge by edge", "-", summary([t * ms for t in one_by_one], "ms", 2)))
        rows.append((f"N = {n}: sum-product (both passes) a depth of the tree at a time (the tracker's), one level",
                     "-", summary([t * ms for t in bp], "ms", 2)))
        rows.append((f"N = {n}: the same segment by segment", "-", summary([t * ms for t in bp_listed], "ms", 2)))
        rows.append((f"N = {n}: max-product (MAP indices), once per frame", "-",
                     summary([t * ms for t in mp], "ms", 2)))
        share = ("within the aim" if frame < FRAME_AIM else
                 "within the goal" if frame < FRAME_GOAL else "ABOVE the goal alone")
        rows.append((f"N = {n}: constraints + BP + best 5, x {LEVELS} levels = per frame",
                     f"whole tracker < {FRAME_GOAL} s/frame (aim {FRAME_AIM} s; thesis 6.2 s on a GPU)",
                     f"{frame:.3f} s ({share})"))
    return {
        "title": "Hand tracker: constraints and belief propagation",
        "rows": rows,
        "ok": per_frame[TRACKER_SAMPLES] < FRAME_AIM,
        "notes": [f"Median of {REPEATS} calls after one warm-up, in one process (numpy, one BLAS thread as the "
                  "tracker runs it). "
                  f"The per-frame figure is {LEVELS} levels of compatibilities, sum-product and the "
                  "S' = 5 best samples; the observation model (rendering and comparing the patches) "
                  f"and the ICP come on top. `ok` checks N = {TRACKER_SAMPLES} (core.handtracking's "
                  f"default) against the {FRAME_AIM} s aim. The cost grows as N^2: every edge "
                  "compares all N x N sample pairs (thesis 4.3.4)."],
    }


if __name__ == "__main__":
    bench_main("handbp", run)
