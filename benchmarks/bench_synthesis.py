"""Benchmark: hand animation synthesis from a trained object (thesis 6.3.3, issue #6).

Issue 6 asks the synthesis of a 250-frame shot in at most 1 s without Blender's I/O, and a
re-synthesis after one key edit in at most 0.2 s. The shot: the camera trained from its
scenario's ground truth (core.animation.train_object on demonstration_from_scenario, not
timed), animated by the artist as the camera scenario stretched to 250 frames (the lens out
and back in: two hand transitions replayed, stretched and blended), with two thumb contact
wishes of 11 frames each on observed contact points 6 mm apart, for another hand than the
demonstrating one (the "large" preset: the state prior and the replays are retargeted).
Timed: a fresh core.synthesis.Synthesizer per run (the object's surface, the retargeted prior,
one grasp synthesis for the first key, the second key polished from it), the same shot again
(every key cached), and the shot after the second wish's point moved by 2 mm (that key
re-solved: polished from the cached one; with ``edit_radius=0`` a new grasp synthesis).
That shot has no object geometry as the scene animates it (an articulated camera without parts),
so the intersection avoidance (core.intersection, ours) is not run there; it is timed on the
sample shots cup_pour (195 frames, a rigid cup) and phone_dial (275 frames, the lid a moving part,
five thumb contact keys), from sample_scenes/shots.py with their committed models, with and
without the avoidance; their goal is the shot's 1 s scaled to 250 frames (phone_dial: 1.1 s).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import bench_main, summary, timed  # noqa: E402

FRAMES = 250
REPEATS = 5
GOAL_SHOT_S = 1.0
GOAL_EDIT_S = 0.2


def run():
    import time

    import numpy as np

    from core.anatomy import default_anatomy
    from core.animation import TrainedObject, demonstration_from_scenario, train_object
    from core.graspmetrics import ObjectSurface
    from core.handmodel import SEGMENT_NAMES
    from core.scenarios import make_scenario
    from core.synthesis import ContactWish, ObjectAnimation, SynthesisSettings, Synthesizer

    demo = make_scenario("camera")
    model = train_object([demonstration_from_scenario(demo)])
    shot = make_scenario("camera", frames=FRAMES)
    hand = default_anatomy(preset="large")
    thumb = SEGMENT_NAMES.index("thumb_dp")
    observed = model.states[1].prior.contacts[thumb]
    a = observed[np.argmin(np.linalg.norm(observed - observed.mean(axis=0), axis=1))]
    b = observed[np.argmin(np.abs(np.linalg.norm(observed - a, axis=1) - 0.006))]
    on_a, on_b = np.zeros(FRAMES, bool), np.zeros(FRAMES, bool)
    on_a[95:106], on_b[115:126] = True, True

    def animation(point_b):
        return ObjectAnimation(shot.fps, shot.object_pose, shot.articulation,
                               [ContactWish("thumb_dp", on_a, a), ContactWish("thumb_dp", on_b, point_b)])

    surface = ObjectSurface(model.mesh_vertices, model.mesh_faces)
    moved = surface.closest_points((b + np.array([0.0, -0.002, 0.0]))[None])[0]
    base, edited = animation(b), animation(moved)
    fresh = timed(REPEATS, lambda: Synthesizer(model, hand).synthesize(base))

    def edit_times(settings):
        # timed by hand: common.timed's warm-up run would fill the cache with the edited key
        out = []
        for _ in range(REPEATS):
            synth = Synthesizer(model, hand, settings)
            synth.synthesize(base)
            began = time.perf_counter()
            synth.synthesize(edited)
            out.append(time.perf_counter() - began)
        return out

    synth = Synthesizer(model, hand)
    result = synth.synthesize(base)
    again = timed(REPEATS, lambda: synth.synthesize(base))
    edit = edit_times(None)
    regrasp = edit_times(SynthesisSettings(edit_radius=0.0))
    keys = [k[2] for k in result.keys if k[1] == "contact"]
    pieces = [k[2] for k in result.keys if k[1] == "transition"]
    steps = np.degrees(np.abs(np.diff(result.angles, axis=0)).max(axis=(1, 2)))
    import statistics

    rows = [
        (f"synthesis of a {FRAMES}-frame shot (2 hand transitions, 2 contact keys, retargeted hand), "
         "fresh synthesizer", f"<= {GOAL_SHOT_S:.0f} s", summary(fresh, "s", 3)),
        ("re-synthesis, nothing changed (both keys cached)", "-", summary([t * 1e3 for t in again], "ms", 1)),
        ("re-synthesis after one key edit (a wish point moved 2 mm; polished from the cached key)",
         f"<= {GOAL_EDIT_S:.1f} s", summary(edit, "s", 3)),
        ("the same edit with edit_radius=0 (a new grasp synthesis for the key)", "-", summary(regrasp, "s", 3)),
    ]
    from sample_scenes import shots as sample_shots

    sample_ok, avoidance_notes = True, []
    for name in ("cup_pour", "phone_dial"):
        sample = sample_shots.shot(name)
        sample_animation = sample_shots.object_animation(sample)
        sample_model = TrainedObject.load(sample.model_path)
        anatomy = default_anatomy()
        medians = {}
        for avoid in (False, True):
            settings = SynthesisSettings(avoid_penetration=avoid)
            times = timed(3, lambda: Synthesizer(sample_model, anatomy, settings).synthesize(sample_animation))
            medians[avoid] = statistics.median(times)
            rows.append((f"sample shot {name} ({sample.frame_count} frames), "
                         f"{'with' if avoid else 'without'} the intersection avoidance",
                         f"<= {GOAL_SHOT_S:.0f} s for 250 frames" if avoid else "-", summary(times, "s", 3)))
        per_250 = medians[True] * FRAMES / sample.frame_count
        sample_ok = sample_ok and per_250 <= GOAL_SHOT_S
        avoided = next(k for k in Synthesizer(sample_model, anatomy).synthesize(sample_animation).keys
                       if k[1] == "intersection avoidance")[2]
        avoidance_notes.append(f"{name} {per_250:.2f} s per 250 frames, the avoidance "
                               f"{medians[True] - medians[False]:.2f} s ({avoided.get('frames', 0)} frames solved, "
                               f"sphere penetration {avoided.get('before_mm', 0):.1f} -> {avoided.get('after_mm', 0):.2f} mm)")
    ok = statistics.median(fresh) <= GOAL_SHOT_S and statistics.median(edit) <= GOAL_EDIT_S and sample_ok
    return {
        "title": "Hand animation synthesis (thesis 6.3.3)",
        "rows": rows,
        "ok": ok,
        "notes": ["Sample shots with the intersection avoidance (core.intersection: Levenberg-Marquardt over "
                  "the penetrating frames, contact keys included): " + "; ".join(avoidance_notes) + ".",
                  f"Median of {REPEATS} runs (the sample shots: 3), one process, the model trained once beforehand (not timed); "
                  f"load average {__import__('os').getloadavg()[0]:.1f} at the end. "
                  f"Keys: " + "; ".join(f"frames {k['first']}-{k['last']} {k['how']} {k['seconds']:.3f} s, "
                                        f"pad miss {k['miss_mm'][0]:.2f} mm" for k in keys)
                  + ". Hand transitions: " + "; ".join(f"{p['before']}->{p['after']} frames {p['first']}-{p['last']} "
                                                       f"(scale {p['scale']:.2f})" for p in pieces)
                  + f". Largest joint-angle step between frames: {steps.max():.1f} degrees (frame {steps.argmax()})."],
    }


if __name__ == "__main__":
    bench_main("synthesis", run)
