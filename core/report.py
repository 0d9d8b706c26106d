"""Reports of runs: one Markdown or HTML page with a run's numbers and pictures (issue #7, "pictures where
people look").

A run is one of:

* a **recording** (``.mcap``): what ``hoi info`` says (core/cli_recording.py: frames, duration,
  resolution, intrinsics, channels, attachments, problems) and, for a tracking result (``hoi track``,
  thesis chapter 4) whose ground truth is at hand, the tracking error of thesis 4.4.1 (mean, median,
  min and max frame error, the gap between adjacent segments) with its per-frame curve
  (core.handmetrics.plot_frame_errors, like thesis figure 4.10). The ground truth is ``truth=`` or
  the recording the track was made from (its ``source`` is ``hoi track <path>``) when that one has
  ground truth; else a curve ``<stem>_error.png`` that ``hoi eval`` left beside the track is shown.
* a **training** (``.hoimodel``, ``hoi train``, thesis 6.2): the object's states, its transitions
  with the hand's offsets relative to them (the learned delays), the demonstrating hand; pictures:
  per state the observed hand poses (figure 6.9, drawn when ``hoi train --plots`` did not leave
  them), per demonstration the distance matrix and column deviation (figure 6.4) or the object's
  speed and the hand's PCA state curve (figure 6.6) where ``hoi train --plots`` wrote them (beside
  the model, in its ``plots/`` folder or in a folder given as ``plots=``; a loaded model no longer
  has the training run to draw them from).
* a **prior** (``.npz``, ``hoi prior build``, thesis 5.2-5.3): its sequences, samples and weights,
  the Parzen kernel width per segment (eq. 5.2) and the contact points (eq. 5.7); picture: the
  density of the samples' segment positions over the object (``<stem>_density.png`` or
  ``<stem>_prior_density.png`` beside the prior when there is one, else drawn: a weighted 2-D
  histogram of the 16 segments' positions in the object frame, three views, over the mesh).
* a **shot**: ``<scene>_metrics.json`` of ``hoi animate --metrics`` (core.shotmetrics: penetration,
  contact distance, joint step), with ``<scene>_metrics.png`` and ``<scene>_contact_sheet.png``
  (``--render``) found beside it, or the manifest ``hoi_batch/<scene>.json`` of ``hoi batch``,
  which names all of the shot's outputs.

Pictures are linked relative to the page. One already inside the page's folder is linked where it
is; any other is copied into ``<page stem>_pictures/`` beside the page (atomically, as pictures
drawn for the page are), so that the page and its pictures can be moved together. Every number in
a table has its unit in the column's or the row's name.
"""

from __future__ import annotations

import html
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import FileFormatError, InvalidInputError
from .files import write_atomic

FORMATS = {".md": "markdown", ".markdown": "markdown", ".html": "html", ".htm": "html"}
KINDS = ("recording", "training", "prior", "shot")
SHOT_METRICS_FORMAT = "hoi.shot-metrics"  # core.shotmetrics, read here without importing its dependencies
BATCH_FORMAT = "hoi-batch-shot"  # core.cli_batch's manifests
TRAINING_PLOTS = ("distance_matrix", "column_std", "object_speed", "hand_states")
UNKNOWN_KIND = ("{path}: hoi report does not know this kind of run; give a recording (.mcap), an object model "
                "(.hoimodel from hoi train), a prior (.npz from hoi prior build) or a shot's metrics "
                "(<scene>_metrics.json from hoi animate --metrics, or hoi batch's manifest hoi_batch/<scene>.json)")


# -- what a page holds ----------------------------------------------------------------------------------------------
@dataclass
class Table:
    """A table: ``columns`` are names with units, ``rows`` lists of cells (str or numbers)."""

    title: str
    columns: list
    rows: list


@dataclass
class Picture:
    caption: str
    path: Path  # where the picture is now (copied beside the page when outside the page's folder)


@dataclass
class Section:
    """One run's part of a page."""

    title: str
    kind: str
    source: Path
    facts: list = field(default_factory=list)  # (name with unit, value)
    tables: list = field(default_factory=list)
    pictures: list = field(default_factory=list)
    notes: list = field(default_factory=list)


def _fmt(value, digits: int = 2) -> str:
    """A table cell: floats with ``digits`` decimals, NaN and None as "-", the rest as text."""
    if value is None:
        return "-"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (float, np.floating)):
        return "-" if not math.isfinite(float(value)) else f"{float(value):.{digits}f}"
    return str(value)


# -- the kinds of runs ------------------------------------------------------------------------------------------
def run_kind(path) -> str:
    """"recording", "training", "prior" or "shot" for the file ``path``; raises FileFormatError
    (missing file, a folder) or InvalidInputError (a kind hoi report does not know)."""
    path = Path(path)
    if not path.exists():
        raise FileFormatError(f"{path}: no such file")
    if path.is_dir():
        raise FileFormatError(f"{path}: is a folder; give the run's file (.mcap, .hoimodel, .npz, _metrics.json)")
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        return "recording"
    if suffix == ".hoimodel":
        return "training"
    if suffix == ".npz":
        return "prior"
    if suffix == ".json":
        kind = _json_format(path)
        if kind in (SHOT_METRICS_FORMAT, BATCH_FORMAT):
            return "shot"
    raise InvalidInputError(UNKNOWN_KIND.format(path=path))


def _json_format(path: Path):
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        raise FileFormatError(f"{path}: not readable as JSON; a shot's metrics (<scene>_metrics.json) or a "
                              "hoi batch manifest is JSON written by hoi") from None
    return data.get("format") if isinstance(data, dict) else None


class Pictures:
    """The pictures of one page: linked where they are inside the page's folder, else copied (or drawn)
    into ``<page stem>_pictures/``."""

    def __init__(self, page: Path):
        self.page = Path(page).absolute()
        self.folder = self.page.parent / f"{self.page.stem}_pictures"
        self.placed = {}  # source -> path beside the page
        self.taken = set()  # names used in the picture folder by this page

    def new(self, name: str) -> Path:
        """A free path in the page's picture folder (``name``, else ``<stem>_2<suffix>``, ...) for a
        picture drawn or copied for the page: two runs' pictures of the same name both stay."""
        self.folder.mkdir(exist_ok=True)
        target, n = self.folder / name, 1
        while target.name in self.taken:
            n += 1
            target = self.folder / f"{Path(name).stem}_{n}{Path(name).suffix}"
        self.taken.add(target.name)
        return target

    def place(self, source) -> Path:
        """``source`` itself when it is inside the page's folder, else its copy beside the page."""
        source = Path(source).absolute()
        if source in self.placed:
            return self.placed[source]
        inside = os.path.commonpath([self.page.parent, source]) == str(self.page.parent)
        if inside:
            target = source
        else:
            target = self.new(source.name)
            data = source.read_bytes()
            write_atomic(target, lambda fh: fh.write(data))
        self.placed[source] = target
        return target

    def link(self, path: Path) -> str:
        return Path(os.path.relpath(path, self.page.parent)).as_posix()


def recording_section(path, pictures: Pictures, truth=None, verify: bool = False) -> Section:
    """A recording: hoi info's description; the tracking error against ground truth where it can be had."""
    import warnings

    from .cli_recording import _describe
    from .recording import open_recording

    path = Path(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # they are listed from rec.warnings
        with open_recording(path) as rec:
            if verify:
                for _ in rec.verify():
                    pass
            info = _describe(rec, checked=verify)
    k = info["intrinsics"]
    section = Section(f"Recording {path.name}", "recording", path)
    section.facts = [
        ("frames", info["frames"]),
        ("duration (s)", _fmt(info["duration_s"], 3)),
        ("frame rate (fps)", _fmt(info["fps"]) if info["fps"] else "-"),
        ("resolution (pixels)", "{} x {}".format(*info["resolution"])),
        ("focal length fx, fy (pixels)", f"{k['fx']:.3f}, {k['fy']:.3f}"),
        ("principal point cx, cy (pixels)", f"{k['cx']:.3f}, {k['cy']:.3f}"),
        ("distortion", f"{info['distortion']['model'] or 'unnamed'} {info['distortion']['coefficients']}"
         if info["distortion"]["coefficients"] else "none"),
        ("hand side", info["hand_side"]),
        ("ground truth", "yes" if info["ground_truth"] else "no"),
        ("source", info["source"] or "(not given)"),
        ("every frame decoded", "yes" if verify else "no (hoi report --verify decodes them)"),
    ]
    section.tables.append(Table("Channels", ["topic", "schema", "messages"],
                                [[c["topic"], c["schema"], c["messages"]] for c in info["channels"]]))
    if info["attachments"]:
        section.tables.append(Table("Attachments", ["name", "media type", "size (bytes)"],
                                    [[a["name"], a["media_type"], a["bytes"]] for a in info["attachments"]]))
    section.notes += [f"warning: {p}" for p in info["problems"]] or ["problems: none found"]
    tracked = any(c["topic"] == "/hand/segments" and c["messages"] for c in info["channels"])
    if info["ground_truth"]:
        section.notes.append("ground truth: its hand channels are the truth a track of it is measured against")
    elif tracked:
        _tracking_error(section, path, info, pictures, truth)
    elif truth is not None:
        section.notes.append(f"no tracking error: {path.name} has no /hand/segments (is it a result of hoi track?)")
    return section


def _truth_of(info: dict, truth):
    """The ground truth to evaluate a track against: ``truth``, else the recording it was tracked from."""
    if truth is not None:
        return Path(truth)
    match = re.fullmatch(r"hoi track (.+)", info.get("source") or "")
    if not match or not Path(match.group(1)).is_file():
        return None
    from .recording import open_recording

    try:
        with open_recording(match.group(1)) as rec:
            return Path(match.group(1)) if rec.ground_truth and rec.channels.get("/hand/keypoints") else None
    except Exception:  # noqa: BLE001 - an unreadable source only means no evaluation here
        return None


def _tracking_error(section: Section, path: Path, info: dict, pictures: Pictures, truth) -> None:
    from .handmetrics import THESIS_FIST_MM, THESIS_GAP_MM, ErrorSummary, plot_frame_errors
    from .handtracking import evaluate_track

    ground = _truth_of(info, truth)
    if ground is None:
        left = path.with_name(f"{path.stem}_error.png")
        if left.is_file():
            section.pictures.append(Picture("tracking error per frame (hoi eval, thesis figure 4.10)",
                                            pictures.place(left)))
        section.notes.append("tracking error: no ground truth at hand (give it with --truth GT.mcap)")
        return
    if not ground.is_file():
        raise FileFormatError(f"{ground}: ground-truth recording not found")
    evaluation = evaluate_track(path, ground)
    summary = ErrorSummary.of(evaluation.errors).millimetres()
    rows = [[key, _fmt(summary[key]), _fmt(THESIS_FIST_MM[key])] for key in ("mean", "median", "min", "max")]
    section.tables.append(Table(f"Tracking error against {ground.name} over {len(evaluation.errors)} frames "
                                "(thesis 4.4.1: mean distance of a segment's two end points, averaged over "
                                "the 16 segments)", ["statistic", "this track (mm)", "thesis fist (mm)"], rows))
    if evaluation.gaps is not None:
        section.facts.append(("mean gap between adjacent segments (mm)",
                              f"{1e3 * float(np.mean(evaluation.gaps)):.2f} (thesis {THESIS_GAP_MM:.2f})"))
    curve = pictures.new(f"{path.stem}_error.png")
    plot_frame_errors(evaluation.errors, curve, title=f"Frame error: {path.name}", frames=evaluation.frames,
                      reference_mm=THESIS_FIST_MM)
    section.pictures.append(Picture(f"tracking error per frame against {ground.name} (thesis figure 4.10)", curve))


def _plot_folders(path: Path, plots) -> list:
    folders = [Path(p) for p in plots or ()] + [path.parent / "plots", path.parent]
    return [f for f in folders if f.is_dir()]


def training_section(path, pictures: Pictures, plots=()) -> Section:
    """An object model: states, transitions and offsets, the demonstrating hand; the training's pictures."""
    from .animation import SCENARIO_SOURCE, TrainedObject, plot_state_poses

    path = Path(path)
    model = TrainedObject.load(path)
    section = Section(f"Training {model.name} ({path.name})", "training", path)
    section.facts = [
        ("object", model.name),
        ("articulations", ", ".join(model.articulation_names) or "none (rigid)"),
        ("states", len(model.states)),
        ("transitions", len(model.transitions)),
        ("demonstrations", ", ".join(model.sources) or "-"),
        ("frame rate of the demonstrations (fps)", _fmt(model.fps)),
        ("demonstrating hand length (mm)", _fmt(1e3 * model.anatomy.hand_length, 1)),
        ("object mesh", f"{len(model.mesh_vertices)} vertices, {len(model.mesh_faces)} triangles"),
    ]
    rows = []
    for s in model.states:
        values = ", ".join(f"{k} {v:.3f}" for k, v in s.articulation.items()) or "-"
        moving = "-" if s.moving is None else ("moving" if s.moving else "still")
        samples = len(s.prior.samples) if s.prior is not None else 0
        rows.append([s.index, s.name, values, moving, s.frames, samples])
    section.tables.append(Table("States (thesis 6.2.1; articulation values in radians for a rotation, metres for a "
                                "slide)", ["state", "name", "articulation (rad or m)", "motion", "observed frames",
                                           "prior samples"], rows))
    names = {s.index: s.name for s in model.states}
    rows = []
    for t in model.transitions:
        observed = np.asarray(t.observed_offsets_s, float).reshape(-1, 2)
        rows.append([f"{names.get(t.before, t.before)} -> {names.get(t.after, t.after)}", t.kind,
                     _fmt(t.object_duration_s), _fmt(t.hand_start_s), _fmt(t.hand_end_s),
                     _fmt(t.hand_end_s - t.hand_start_s), len(t.replay_angles), len(observed),
                     _fmt(float(observed[:, 0].std())) if len(observed) > 1 else "-", t.source or "-"])
    if rows:
        section.tables.append(Table(
            "Transitions (thesis 6.2.2): the hand's transition relative to the object transition's midpoint "
            "(negative: before it)",
            ["object transition", "kind", "object duration (s)", "hand start (s)", "hand end (s)",
             "hand duration (s)", "replay frames", "observations", "start spread (s)", "kept observation"], rows))
    else:
        section.notes.append("no transitions: a single-state model (the hand holds the object one way)")
    folders = _plot_folders(path, plots)

    def find(name):
        for folder in folders:
            if (folder / name).is_file():
                return folder / name
        return None

    for s in model.states:
        name = f"{model.name}_state{s.index}_poses.png"
        found = find(name)
        if found is None:
            found = pictures.new(name)
            plot_state_poses(model, s.index, found)
        section.pictures.append(Picture(f"state {s.name!r}: observed hand poses in object coordinates "
                                        "(thesis figure 6.9)", pictures.place(found)))
    captions = {"distance_matrix": "distance matrix of the object's scans (thesis figure 6.4a)",
                "column_std": "column deviation of the distance matrix (thesis figure 6.4b)",
                "object_speed": "the object's speed (still / moving states)",
                "hand_states": "the hand's PCA state curve with its intervals (thesis figure 6.6)"}
    missing = []
    for source in model.sources:
        stem = Path(source[len(SCENARIO_SOURCE):] if source.startswith(SCENARIO_SOURCE) else source).stem
        for plot in TRAINING_PLOTS:
            found = find(f"{stem}_{plot}.png")
            if found is not None:
                section.pictures.append(Picture(f"{stem}: {captions[plot]}", pictures.place(found)))
        if not any(find(f"{stem}_{plot}.png") for plot in TRAINING_PLOTS):
            missing.append(stem)
    if missing:
        section.notes.append(f"no training plots of {', '.join(missing)} found in "
                             f"{', '.join(str(f) for f in folders)}: 'hoi train --plots DIR' writes them (a saved model "
                             "keeps no training run to draw them from); give the folder with --plots DIR")
    return section


def plot_prior_density(prior, path, bin_mm: float = 2.0) -> None:
    """A PNG of where the prior puts the hand: the density of the 16 segments' positions in the object
    frame, each sample with its weight, smoothed with the segments' median kernel width (the
    translation part of eq. 5.2's Parzen kernel), in three views (object x-y, x-z, y-z, millimetres)
    over points of the object mesh; each view scaled to its own maximum. prior : a core.prior.HandPrior;
    bin_mm : the histogram's bin size, millimetres."""
    from scipy.ndimage import gaussian_filter

    from .plots import check_png_path, pyplot, save_png

    check_png_path(path)
    positions = 1e3 * np.asarray(prior.samples)[:, :, :3, 3]  # (M, 16, 3) mm
    weights = np.repeat(np.asarray(prior.weights, float)[:, None], positions.shape[1], axis=1).ravel()
    points = positions.reshape(-1, 3)
    mesh = 1e3 * np.asarray(prior.mesh_vertices, float)
    if len(mesh) > 4000:
        mesh = mesh[np.random.default_rng(0).choice(len(mesh), 4000, replace=False)]
    kernel_mm = float(np.median(1e3 * np.asarray(prior.sigma, float)))
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(11, 4), dpi=100)
    for ax, (a, b) in zip(axes, ((0, 1), (0, 2), (1, 2))):
        both = np.concatenate([points[:, [a, b]], mesh[:, [a, b]]])
        low, high = both.min(axis=0) - 3 * kernel_mm, both.max(axis=0) + 3 * kernel_mm
        bins = np.maximum(np.ceil((high - low) / bin_mm).astype(int), 2)
        hist, xe, ye = np.histogram2d(points[:, a], points[:, b], bins=bins, weights=weights,
                                      range=[[low[0], high[0]], [low[1], high[1]]])
        hist = gaussian_filter(hist, sigma=max(kernel_mm / bin_mm, 0.5))
        hist = np.ma.masked_less(hist / hist.max(), 0.01) if hist.max() > 0 else np.ma.masked_all(hist.shape)
        ax.scatter(mesh[:, a], mesh[:, b], s=1, color="0.6", lw=0)
        image = ax.pcolormesh(xe, ye, hist.T, cmap="magma_r", vmin=0.0, vmax=1.0, alpha=0.8)
        ax.set_xlabel("xyz"[a] + " (mm)")
        ax.set_ylabel("xyz"[b] + " (mm)")
        ax.set_aspect("equal", adjustable="datalim")
    fig.colorbar(image, ax=list(axes), shrink=0.8, label="density of segment positions (1: the view's maximum)")
    fig.suptitle(f"prior density (thesis 5.2): {len(prior.samples)} samples, {len(prior.sequence_names)} sequence(s); "
                 f"16 segment positions, object frame, smoothed {kernel_mm:.1f} mm", fontsize=9)
    save_png(fig, path)


def prior_section(path, pictures: Pictures) -> Section:
    """A prior: sequences, samples, kernel widths, contacts; its density picture."""
    from .handmodel import SEGMENT_NAMES
    from .prior import HandPrior

    path = Path(path)
    prior = HandPrior.load(path)
    counts = prior.samples_per_sequence()
    section = Section(f"Prior {path.name}", "prior", path)
    section.facts = [
        ("samples", len(prior.samples)),
        ("sequences", len(prior.sequence_names)),
        ("object mesh", f"{len(prior.mesh_vertices)} vertices, {len(prior.mesh_faces)} triangles"),
        ("rotation scale of the 6-D distance (mm per radian)", _fmt(1e3 * prior.rotation_scale, 0)),
        ("retargeted to one hand", f"yes, hand length {1e3 * prior.anatomy.hand_length:.1f} mm"
         if prior.anatomy is not None else "no"),
    ]
    section.tables.append(Table("Sequences (each carries the same total weight)",
                                ["sequence", "samples", "weight", "hand length (mm)"],
                                [[name, int(counts[k]), _fmt(float(prior.weights[prior.sequence_index == k].sum()), 3),
                                  _fmt(1e3 * prior.anatomies[k].hand_length, 1)]
                                 for k, name in enumerate(prior.sequence_names)]))
    presence = prior.contact_presence
    section.tables.append(Table("Kernel widths per segment (eq. 5.2) and contact points (eq. 5.7)",
                                ["segment", "kernel width (mm)", "contact points", "contact width (mm)",
                                 "touching share (%)"],
                                [[name, _fmt(1e3 * prior.sigma[s], 1), len(prior.contacts[s]),
                                  _fmt(1e3 * prior.contact_sigma[s], 1),
                                  _fmt(100.0 * presence[s], 0) if presence is not None else "-"]
                                 for s, name in enumerate(SEGMENT_NAMES)]))
    for name in (f"{path.stem}_density.png", f"{path.stem}_prior_density.png"):
        if (path.parent / name).is_file():
            picture = pictures.place(path.parent / name)
            break
    else:
        picture = pictures.new(f"{path.stem}_prior_density.png")
        plot_prior_density(prior, picture)
    section.pictures.append(Picture("density of the samples' segment positions over the object", picture))
    return section


def shot_section(path, pictures: Pictures) -> Section:
    """A shot: its metrics (penetration, contact distance, joint step) and pictures."""
    path = Path(path)
    data = json.loads(path.read_text(encoding="utf-8"))
    outputs = {}
    manifest = None
    if data.get("format") == BATCH_FORMAT:
        manifest = data
        outputs = {k: Path(v["path"]) for k, v in (data.get("outputs") or {}).items() if isinstance(v, dict)}
        metrics_path = outputs.get("metrics_json")
        data = None
        if metrics_path is not None:
            if not metrics_path.is_file():
                raise FileFormatError(f"{path}: its metrics {metrics_path} are missing; run the shot again "
                                      "(hoi batch without --resume)")
            data = json.loads(metrics_path.read_text(encoding="utf-8"))
        stem = Path(manifest.get("blend", path.stem)).stem
    else:
        metrics_path = path
        stem = path.name[:-len("_metrics.json")] if path.name.endswith("_metrics.json") else path.stem
        outputs = {"metrics_png": path.with_name(f"{stem}_metrics.png"),
                   "png": path.with_name(f"{stem}_contact_sheet.png")}
    if data is not None and data.get("format") != SHOT_METRICS_FORMAT:
        raise FileFormatError(f"{metrics_path}: not a shot's metrics (format {data.get('format')!r}, expected "
                              f"{SHOT_METRICS_FORMAT!r}); hoi animate --metrics DIR writes them")
    section = Section(f"Shot {stem}", "shot", path)
    if manifest is not None:
        first, last = (manifest.get("frames") or [None, None])[:2]
        section.facts += [("scene", manifest.get("blend")), ("action", manifest.get("action") or "-"),
                          ("frames", f"{first}-{last}" if first is not None else "-"),
                          ("batch time (s)", _fmt(manifest.get("seconds"), 1)),
                          ("finished", manifest.get("finished") or "-")]
        if outputs.get("fbx"):
            section.facts.append(("FBX", str(outputs["fbx"])))
    if data is not None:
        summary = data.get("summary") or {}
        try:
            section.facts += [("scene file", data.get("shot") or "-")] if manifest is None else []
            section.tables.append(Table("Shot metrics (core.shotmetrics; goals: penetration and contact distance "
                                        "at most 2 mm, joint steps at most 5 degrees a frame)",
                                        ["quantity", "value"], [
                ["frames", summary["frames"]],
                ["max penetration of the hand into the object (mm)", _fmt(summary["max_penetration_mm"])],
                ["frame of the max penetration (0 = first frame)", summary["max_penetration_frame"]],
                ["frames with more than 2 mm penetration", summary["frames_over_2mm"]],
                ["max contact distance (mm)", _fmt(summary.get("max_contact_mm"))],
                ["max joint step between frames (degrees)", _fmt(summary["max_joint_step_deg"], 1)]]))
            contacts = summary.get("contacts") or {}
        except (KeyError, TypeError) as exc:
            raise FileFormatError(f"{metrics_path}: its summary lacks {exc}; write the metrics again with "
                                  "hoi animate --metrics DIR") from None
        if contacts:
            section.tables.append(Table("Contact keys: the distance of the keyed segment to its contact point",
                                        ["contact", "segment", "active frames", "max (mm)", "mean (mm)", "worst frame"],
                                        [[k, c["segment"], c["active_frames"], _fmt(c["max_mm"]), _fmt(c["mean_mm"]),
                                          c["worst_frame"]] for k, c in sorted(contacts.items(), key=lambda i: int(i[0]))]))
    else:
        section.notes.append("no metrics: the shot ran without --metrics")
    for key, caption in (("metrics_png", "penetration, contact distance and joint step per frame"),
                         ("png", "contact sheet")):
        picture = outputs.get(key)
        if picture is not None and picture.is_file():
            section.pictures.append(Picture(caption, pictures.place(picture)))
        elif picture is not None:
            section.notes.append(f"no {caption}: {picture} does not exist")
    frames = outputs.get("frames_dir")
    if frames is not None and frames.is_dir():
        section.facts.append(("rendered frames", f"{len(list(frames.glob('*.png')))} in {frames}"))
    return section


def section_of(path, pictures: Pictures, truth=None, plots=(), verify: bool = False) -> Section:
    kind = run_kind(path)
    if kind == "recording":
        return recording_section(path, pictures, truth=truth, verify=verify)
    if kind == "training":
        return training_section(path, pictures, plots=plots)
    if kind == "prior":
        return prior_section(path, pictures)
    return shot_section(path, pictures)


# -- pages ---------------------------------------------------------------------------------------------------------
def _md_cell(value) -> str:
    return str(value).replace("|", "\\|").replace("\n", " ")


def render_markdown(title: str, sections, pictures: Pictures) -> str:
    lines = [f"# {title}", ""]
    for section in sections:
        lines += [f"## {section.title}", "", f"`{section.source}` ({section.kind})", ""]
        if section.facts:
            lines += ["| | |", "|---|---|"] + [f"| {_md_cell(k)} | {_md_cell(v)} |" for k, v in section.facts] + [""]
        for table in section.tables:
            lines += [f"**{table.title}**", "", "| " + " | ".join(map(_md_cell, table.columns)) + " |",
                      "|" + "---|" * len(table.columns)]
            lines += ["| " + " | ".join(_md_cell(_fmt(c)) for c in row) + " |" for row in table.rows] + [""]
        for note in section.notes:
            lines += [f"- {note}"]
        if section.notes:
            lines.append("")
        for picture in section.pictures:
            lines += [f"![{picture.caption}]({pictures.link(picture.path)})", "", f"*{picture.caption}*", ""]
    return "\n".join(lines).rstrip() + "\n"


def render_html(title: str, sections, pictures: Pictures) -> str:
    e = html.escape
    out = ["<!DOCTYPE html>", "<html><head><meta charset=\"utf-8\">", f"<title>{e(title)}</title>",
           "<style>body{font-family:sans-serif;max-width:70em;margin:2em auto;padding:0 1em}"
           "table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #bbb;padding:.2em .6em;"
           "text-align:left}th{background:#eee}img{max-width:100%}figure{margin:1em 0}</style>",
           "</head><body>", f"<h1>{e(title)}</h1>"]
    for section in sections:
        out += [f"<h2>{e(section.title)}</h2>", f"<p><code>{e(str(section.source))}</code> ({e(section.kind)})</p>"]
        if section.facts:
            out.append("<table>" + "".join(f"<tr><th>{e(str(k))}</th><td>{e(str(v))}</td></tr>"
                                           for k, v in section.facts) + "</table>")
        for table in section.tables:
            out.append(f"<p><b>{e(table.title)}</b></p><table><tr>" + "".join(f"<th>{e(str(c))}</th>" for c in table.columns)
                       + "</tr>" + "".join("<tr>" + "".join(f"<td>{e(_fmt(c))}</td>" for c in row) + "</tr>"
                                           for row in table.rows) + "</table>")
        if section.notes:
            out.append("<ul>" + "".join(f"<li>{e(n)}</li>" for n in section.notes) + "</ul>")
        for picture in section.pictures:
            out.append(f"<figure><img src=\"{e(pictures.link(picture.path))}\" alt=\"{e(picture.caption)}\">"
                       f"<figcaption>{e(picture.caption)}</figcaption></figure>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def page_format(path) -> str:
    """"markdown" or "html" from the page's file name; InvalidInputError for another ending."""
    fmt = FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise InvalidInputError(f"{path}: name the report OUT.md (Markdown) or OUT.html (HTML)")
    return fmt


def write_report(runs, out, truth=None, plots=(), verify: bool = False, title: str | None = None) -> dict:
    """Write one page ``out`` (.md or .html) with a section per run; returns {"page", "pictures", "kinds"}.

    runs : paths of recordings, object models, priors, shot metrics or hoi batch manifests (kinds are
    told by the file, :func:`run_kind`); every run is checked before anything is written.
    truth : a ground-truth recording for the tracking results among the runs; plots : folders where
    hoi train --plots wrote a training's pictures. The page is written atomically, last.
    Raises FileFormatError / InvalidInputError / ExportError naming the run or the path.
    """
    page = Path(out)
    fmt = page_format(page)
    if not page.absolute().parent.is_dir():
        from .errors import ExportError

        raise ExportError(f"{out}: the folder {page.absolute().parent} does not exist; create it or choose another")
    if page.is_dir():
        raise InvalidInputError(f"{out}: is a folder; name the report OUT.md or OUT.html")
    runs = [Path(r) for r in runs]
    if not runs:
        raise InvalidInputError("no run given: hoi report RUN... -o OUT.md")
    kinds = [run_kind(r) for r in runs]  # every kind known before a picture is drawn
    if truth is not None and not Path(truth).is_file():
        raise FileFormatError(f"{truth}: ground-truth recording not found")
    for folder in plots or ():
        if not Path(folder).is_dir():
            raise FileFormatError(f"--plots {folder}: no such folder")
    pictures = Pictures(page)
    sections = [section_of(r, pictures, truth=truth, plots=plots, verify=verify) for r in runs]
    title = title or ("Report: " + ", ".join(r.name for r in runs))
    text = (render_markdown if fmt == "markdown" else render_html)(title, sections, pictures)
    write_atomic(page, lambda fh: fh.write(text), mode="w")
    return {"page": page.absolute(), "pictures": [p.path for s in sections for p in s.pictures], "kinds": kinds}


__all__ = ["KINDS", "Table", "Picture", "Section", "Pictures", "run_kind", "recording_section", "training_section",
           "prior_section", "shot_section", "plot_prior_density", "render_markdown", "render_html", "write_report"]
