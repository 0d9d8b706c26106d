"""Benchmark: building the object-dependent hand pose prior (thesis 5.2, 5.6.2).

Issue 5 asks prior building for 21 sequences in at most 2 s on this machine;
the thesis took about 35 s per prior on its GPU (25 s to load the database and
adapt the hand anatomy, 10 s to warp). The training data are the cup
scenario's ground truth (core.scenarios, no rendering): seven persons
(``persons(7)``) on each of the three cups, each with its own grip variation
(seed = person), the firmly held frames chosen by ``firm_grasp_frames``.
Timed separately: the observations (object coordinates, segmentation and
contacts, per sequence), ``build_prior`` (pooling, equal sequence weights, the
nearest-neighbour kernel widths) for each cup's seven sequences (one prior
per cup, as the thesis's figure 5.12), retargeting the three priors to a new
hand (the thesis's "adapt hand anatomy"), their file round trip, and evaluating log p_prior
(eq. 5.2) for 64 samples of every segment, one tracker level's worth. The
scenario authoring of each new hand (about 2 s, cached) is not timed.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import bench_main, summary, timed  # noqa: E402

CUPS = ("cup_big", "cup_medium", "cup_tiny")
PERSONS = 7
REPEATS = 5
GOAL_S = 2.0
THESIS_S = 35.0


def run():
    import statistics
    import tempfile
    import time

    import numpy as np

    from core.anatomy import default_anatomy
    from core.handmodel import N_SEGMENTS, SEGMENT_NAMES
    from core.prior import HandPrior, build_prior, sequence_from_scenario
    from core.scenarios import make_scenario, persons

    hands = persons(PERSONS)
    scenarios, sequences, observe = {}, {}, []
    for cup in CUPS:
        scenarios[cup] = [make_scenario("cup", cup=cup, anatomy=hand, seed=i, grip_variation=True)
                          for i, hand in enumerate(hands)]
        sequences[cup] = []
        for i, scenario in enumerate(scenarios[cup]):
            start = time.perf_counter()
            sequences[cup].append(sequence_from_scenario(scenario, name=f"{cup}:person{i}"))
            observe.append(time.perf_counter() - start)
    per_cup = {cup: timed(REPEATS, lambda cup=cup: build_prior(sequences[cup])) for cup in CUPS}
    three = timed(REPEATS, lambda: [build_prior(sequences[cup]) for cup in CUPS])
    priors = [build_prior(sequences[cup]) for cup in CUPS]
    target = default_anatomy(preset="large")
    retarget = timed(REPEATS, lambda: [p.retargeted(target) for p in priors])
    with tempfile.TemporaryDirectory() as folder:
        paths = [Path(folder) / f"{cup}.npz" for cup in CUPS]
        files = timed(REPEATS, lambda: [(p.save(f), HandPrior.load(f)) for p, f in zip(priors, paths)])
        size_mb = sum(f.stat().st_size for f in paths) / 1e6
    rng = np.random.default_rng(0)
    big = priors[0]
    queries = big.samples[rng.integers(0, len(big.samples), 64)].copy()
    queries[..., :3, 3] += rng.normal(0.0, 0.005, queries[..., :3, 3].shape)
    density = timed(REPEATS, lambda: [big.log_density(s, queries[:, s]) for s in range(N_SEGMENTS)])

    pipeline = sum(observe) + statistics.median(three) + statistics.median(retarget)
    ms = 1000.0
    rows = [
        (f"observations of one sequence (object frame, segmentation, contacts), {len(observe)} sequences",
         "-", summary(observe, "s", 3)),
    ]
    for cup in CUPS:
        prior = build_prior(sequences[cup])
        rows.append((f"build_prior, {cup}: {PERSONS} sequences, {len(prior.samples)} samples", "-",
                     summary([t * ms for t in per_cup[cup]], "ms", 1)))
    rows += [
        (f"build_prior for 21 sequences (3 cups x {PERSONS}, one prior per cup)",
         f"<= {GOAL_S:.0f} s (thesis about {THESIS_S:.0f} s per prior on its GPU)",
         summary(three, "s", 3)),
        (f"retarget the three priors ({sum(len(p.samples) for p in priors)} samples) to a new hand (5.4.1)",
         "thesis 25 s per prior with loading", summary(retarget, "s", 3)),
        (f"save + load the three priors ({size_mb:.1f} MB)", "-", summary(files, "s", 3)),
        ("log p_prior (eq. 5.2) of 64 poses for each of the 16 segments (cup_big prior)", "-",
         summary([t * ms for t in density], "ms", 2)),
        ("whole: 21 observations + three priors + retargeting them",
         f"<= {GOAL_S:.0f} s (thesis about {THESIS_S:.0f} s per prior)", f"{pipeline:.2f} s"),
    ]
    sigma_rows = []
    for cup in CUPS:
        prior = build_prior(sequences[cup])
        contacts = {SEGMENT_NAMES[s]: len(prior.contacts[s]) for s in (3, 6, 9)}
        sigma_rows.append(
            f"{cup}: sigma {ms * prior.sigma.min():.1f}-{ms * prior.sigma.max():.1f} mm (median "
            f"{ms * np.median(prior.sigma):.1f}), contact sigma of the distal phalanges "
            + ", ".join(f"{SEGMENT_NAMES[s]} {ms * prior.contact_sigma[s]:.1f} mm" for s in (3, 6, 9))
            + "; contact points " + ", ".join(f"{k} {v}" for k, v in contacts.items()))
    ok = pipeline <= GOAL_S
    return {
        "title": "Prior building (thesis 5.2, 5.6.2)",
        "rows": rows,
        "ok": ok,
        "notes": [f"Median of {REPEATS} runs after one warm-up, one process. Ground-truth training data: "
                  f"core.scenarios.persons({PERSONS}) on each cup, grip varied per person "
                  "(grip_variation=True); the firmly held frames of each sequence chosen by "
                  "firm_grasp_frames (hand and object velocities, thesis 5.3).",
                  "Kernel widths (maximum nearest-neighbour distance x 10, within 5-30 mm): "
                  + "; ".join(sigma_rows) + "."],
    }


if __name__ == "__main__":
    bench_main("prior", run)
