"""Benchmark: object states (thesis 6.2.2, equation 6.1, figure 6.4).

The distance matrix between every pair of a recording's scans is the costly
step (F^2 / 2 pairs). Timed on the committed samples with the three alignments
of ``core.objectstates`` (``reference``: every scan ICP-aligned once to the
scan with the most points, then all pairs compared by one vectorised
nearest-point query per scan, the default; ``none``: the object poses alone;
``pairwise``: point-to-point ICP per pair, the thesis's "global ICP
alignment" of the two scans), and what each gives: the scan-based
transitions' midpoints against the ground-truth articulation's mid crossings.
Reading the frames (skin detection, back-projection) is timed apart. The
camera sample's lens is never in view (see tests/core/test_objectstates.py),
so only the phone's midpoints are compared.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import bench_main  # noqa: E402

SAMPLES = ("camera", "phone")
GOAL_S = 10.0        # a 250-frame recording's matrix: training stays interactive


def run():
    import time

    import numpy as np

    from core.objectstates import StateSettings, frame_scan, iter_distance_matrix, k_medoids, segment
    from core.jobs import run as run_job
    from core.recording import open_recording

    rows, notes = [], []
    for name in SAMPLES:
        path = Path(__file__).resolve().parents[1] / "sample_scenes" / "recordings" / f"{name}.mcap"
        settings = StateSettings()
        start = time.perf_counter()
        with open_recording(path) as rec:
            v, _ = rec.object_mesh()
            bounds = np.stack([v.min(axis=0), v.max(axis=0)])
            scans, arts = [], []
            for frame in rec.iter_frames():
                scans.append(frame_scan(frame, rec.calibration, bounds, settings))
                arts.append(list(frame.articulation.values())[0])
        read = time.perf_counter() - start
        F = len(scans)
        counts = [len(s) for s in scans]
        s = np.asarray(arts)
        s = (s - s.min()) / np.ptp(s)
        i = np.flatnonzero(np.diff(np.sign(s - 0.5)) != 0)
        truth = i + (0.5 - s[i]) / (s[i + 1] - s[i])
        rows.append((f"{name}.mcap: read {F} frames (skin, scans of {min(counts)}-{max(counts)} points)", "-",
                     f"{read:.2f} s"))
        for align in ("reference", "none", "pairwise"):
            st = StateSettings(align=align)
            start = time.perf_counter()
            D = run_job(iter_distance_matrix(scans, st))
            seconds = time.perf_counter() - start
            med = k_medoids(D)
            _, found = segment(D[:, med], D[np.ix_(med, med)], st.state_band, st.min_run_frames)
            mids = [t.midpoint for t in found]
            if name == "phone" and len(mids) == len(truth):
                what = "midpoints " + ", ".join(f"{m:.1f}" for m in mids) + " (truth " + ", ".join(
                    f"{t:.1f}" for t in truth) + f"; worst {np.max(np.abs(np.subtract(mids, truth))):.1f} frames)"
            else:
                what = f"{len(found)} transitions (truth: {len(truth)})"
            rows.append((f"{name}.mcap: distance matrix, {align}, {F * (F - 1) // 2} pairs",
                         f"<= {GOAL_S:.0f} s" if align == "reference" else "-", f"{seconds:.2f} s; {what}"))
    notes.append("One run each, one process; 200 query points per scan against up to 5000 points of the "
                 "other scan; ICP: 10 point-to-point iterations, pairs within 10 mm.")
    return {"title": "Object states: distance matrix of eq. 6.1 (thesis 6.2.2)", "rows": rows, "notes": notes}


if __name__ == "__main__":
    bench_main("objectstates", run)
