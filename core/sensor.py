"""The sensor model: what a range camera does to a perfect rendered depth image (thesis 3.1).

Applied in this order to a :class:`core.render.RenderedFrame`, each step
configurable and off-able:

1. **Working range**: depth outside ``range_m`` (default 0.3..4 m) is no data.
2. **Grazing angles**: where the angle between the surface normal and the
   viewing ray exceeds ``grazing_deg`` (default 75 degrees) the surface
   returns no usable pattern (structured light) or signal (time of flight):
   no data. ``grazing_deg=None`` turns it off. Nguyen, Izadi and Lovell
   (2012, "Modeling Kinect sensor noise for improved 3D reconstruction and
   tracking", 3DIMPVT) measured the axial noise of a Kinect to stay flat up
   to about 60 to 70 degrees and to grow steeply beyond; 75 degrees leaves a
   thin rim of missing data along the fingers' sides.
3. **Edge artefacts of fast lateral motion** (thesis figure 3.2, bottom row:
   "Fast lateral movement of fine structures causes artifacts. In this
   example, the edges of the fingers are strongly corrupted."). The system
   of thesis 3.1 decodes a temporal sequence of phase-shifted patterns
   (Weise 2009); a surface that moves across the image while the patterns
   are shown mixes phases of itself and of what lies next to it, so decoding
   fails in a band along its silhouette about as wide as its image-space
   motion during the sequence. Model: the moving edges are the silhouette
   pixels (a neighbour is background, another label, or more than
   ``edge_jump_m`` deeper) whose image-space motion since the previous frame
   (``core.render.image_motion``, from the ground truth) exceeds
   ``motion_threshold_px``; every pixel within ``motion_band * motion`` pixels
   (at most ``motion_band_max_px``) of such an edge is corrupted. On the
   moving surface a corrupted pixel is dropped with probability
   ``motion_drop``, otherwise its depth gets a Gaussian error of
   ``motion_error_mm`` per pixel of motion (sigma); on the other side of the
   edge (background, or a surface behind) a pixel gets, with probability
   ``motion_spill``, a spurious depth near that of the moving surface. Off
   with ``motion_artefacts=False``; no motion given (first frame): no
   artefacts.
4. **Depth noise**: Gaussian, sigma ``noise_mm * (z / noise_ref_m)**2``
   millimetres. The quadratic growth with depth is that of triangulating
   sensors (structured light, stereo; Khoshelham and Elberink 2012,
   "Accuracy and resolution of Kinect depth data for indoor mapping
   applications", Sensors 12(2)). The default, 1 mm at 0.7 m, lies between
   the thesis's structured-light system ("sub-millimeter accuracy for a
   working volume of 60^3 cm^3", 3.1) and a Kinect (about 1.4 mm at 0.7 m
   by Nguyen et al.'s fit 1.2 mm + 1.9 mm/m^2 (z - 0.4 m)^2). 0 turns it off.
5. **Quantisation** to ``quantise_mm`` (default 1 mm, the unit of the 16UC1
   images of the recording format). 0 turns it off.

Color: Gaussian noise of ``color_noise`` 8-bit levels (sigma) on every
channel (0 turns it off), rounded to integers; synthetic captures add it on
the rendered surfaces only (their background is an empty, uniform void).

For speed, a frame's noise image (depth and color alike) is a window, at a
random offset per frame, of one long Gaussian sequence drawn once per seed
and image size; pixel i takes element offset + i.

Every random draw comes from a generator seeded by (``seed``, the frame
index, the step), so a frame's result depends on nothing but the seed, the
frame index and its inputs, and turning one step off leaves the random draws
of the others unchanged.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from .errors import InvalidInputError

_RANGE, _GRAZING, _MOTION, _NOISE, _COLOR = range(5)
_NOISE_OFFSETS = 1 << 16


@dataclass
class SensorModel:
    """A configurable range-camera model (see the module docstring); all lengths as named."""

    noise_mm: float = 1.0                 # depth noise sigma at noise_ref_m; 0 = off
    quantise_mm: float = 1.0              # depth step; 0 = off
    grazing_deg: float | None = 75.0      # drop beyond this normal-to-ray angle; None = off
    motion_artefacts: bool = True         # edge artefacts of fast lateral motion (figure 3.2)
    seed: int = 0
    noise_ref_m: float = 0.7
    range_m: tuple | None = (0.3, 4.0)    # working range (near, far); None = off
    motion_threshold_px: float = 1.5      # edges moving less than this (px / frame) are clean
    motion_band: float = 0.5              # corrupted band width per pixel of motion
    motion_band_max_px: float = 6.0
    motion_drop: float = 0.6              # probability a corrupted pixel of the moving surface is dropped
    motion_error_mm: float = 3.0          # sigma of the error of the others, per pixel of motion
    motion_spill: float = 0.3             # probability of a spurious depth beside a moving edge
    edge_jump_m: float = 0.01             # a depth step larger than this is an edge
    color_noise: float = 1.5              # sigma in 8-bit levels; 0 = off

    def __post_init__(self):
        def non_negative(name):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.floating, np.integer)) or not np.isfinite(value) or value < 0:
                raise InvalidInputError(f"sensor parameter {name} must be a number >= 0, not {value!r}")

        for name in ("noise_mm", "quantise_mm", "noise_ref_m", "motion_threshold_px", "motion_band",
                     "motion_band_max_px", "motion_error_mm", "edge_jump_m", "color_noise"):
            non_negative(name)
        if self.noise_ref_m == 0:
            raise InvalidInputError("sensor parameter noise_ref_m must be > 0")
        for name in ("motion_drop", "motion_spill"):
            non_negative(name)
            if getattr(self, name) > 1:
                raise InvalidInputError(f"sensor parameter {name} is a probability (0..1), not {getattr(self, name)}")
        if self.grazing_deg is not None:
            non_negative("grazing_deg")
            if self.grazing_deg > 90:
                raise InvalidInputError(f"sensor parameter grazing_deg must lie in 0..90, not {self.grazing_deg}")
        if self.range_m is not None:
            near, far = (float(x) for x in self.range_m)
            if not 0 <= near < far:
                raise InvalidInputError(f"sensor parameter range_m must be (near, far) with 0 <= near < far, "
                                        f"not {self.range_m}")
            self.range_m = (near, far)
        self.motion_artefacts = bool(self.motion_artefacts)
        self.seed = int(self.seed)
        self._tables = {}

    # -- construction from a preset / option string --------------------------------------
    @classmethod
    def from_spec(cls, spec, seed: int = 0) -> "SensorModel":
        """A model from a preset name and ``key=value`` overrides: "default", "none",
        "default,noise_mm=2,motion_artefacts=off", "none,grazing_deg=80"; a dict
        of overrides of the default; or a SensorModel (copied with ``seed``).
        """
        if isinstance(spec, SensorModel):
            return replace(spec, seed=seed)
        if spec is None:
            spec = "default"
        if isinstance(spec, dict):
            return cls._with(dict(spec), seed, str(spec))
        if not isinstance(spec, str):
            raise InvalidInputError(f"sensor noise must be a preset name, 'key=value' list or SensorModel, "
                                    f"not {type(spec).__name__}")
        items = [s.strip() for s in spec.split(",") if s.strip()]
        preset = "default"
        if items and "=" not in items[0]:
            preset = items.pop(0)
        if preset not in SENSOR_PRESETS:
            raise InvalidInputError(f"unknown sensor preset {preset!r}; choose one of "
                                    f"{', '.join(SENSOR_PRESETS)} (then key=value overrides)")
        values = dict(SENSOR_PRESETS[preset])
        names = {f.name: f for f in fields(cls) if f.name != "seed"}
        for item in items:
            if "=" not in item:
                raise InvalidInputError(f"sensor option {item!r}: expected key=value after the preset")
            key, text = (s.strip() for s in item.split("=", 1))
            if key not in names:
                raise InvalidInputError(f"unknown sensor option {key!r}; options: {', '.join(names)}")
            values[key] = _parse_value(key, text)
        return cls._with(values, seed, spec)

    @classmethod
    def _with(cls, values: dict, seed: int, what: str) -> "SensorModel":
        names = {f.name for f in fields(cls)} - {"seed"}
        unknown = set(values) - names
        if unknown:
            raise InvalidInputError(f"unknown sensor option {sorted(unknown)[0]!r} in {what}; "
                                    f"options: {', '.join(sorted(names))}")
        return cls(**values, seed=seed)

    def describe(self) -> str:
        """The parameters as one ``key=value,...`` line (a valid ``from_spec`` override list)."""
        parts = []
        for key, value in asdict(self).items():
            if key == "seed":
                continue
            if isinstance(value, (tuple, list)):
                value = "..".join(f"{x:g}" for x in value)
            elif isinstance(value, bool):
                value = "on" if value else "off"
            elif value is None:
                value = "off"
            elif isinstance(value, float):
                value = f"{value:g}"
            parts.append(f"{key}={value}")
        return ",".join(parts)

    # -- application ----------------------------------------------------------------------
    def _rng(self, frame: int, step: int) -> np.random.Generator:
        return np.random.default_rng([self.seed & 0xFFFFFFFF, int(frame), step])

    def apply(self, rendered, motion_px=None, frame: int = 0) -> np.ndarray:
        """Sensor depth of a rendered frame: (H, W) float32 metres, NaN = no data.

        rendered : core.render.RenderedFrame (depth, label, normals and
            view_dirs are used).
        motion_px : (H, W) image-space motion of the surface since the
            previous frame (``core.render.image_motion``), or None.
        frame : frame index (seeds the random draws).
        """
        depth = np.array(rendered.depth, dtype=np.float32)
        label = np.asarray(rendered.label)
        if depth.ndim != 2 or label.shape != depth.shape:
            raise InvalidInputError(f"rendered depth {depth.shape} and label {label.shape} must be the same (H, W)")
        if motion_px is not None:
            motion_px = np.asarray(motion_px, dtype=np.float32)
            if motion_px.shape != depth.shape:
                raise InvalidInputError(f"motion image {motion_px.shape} must match the depth image {depth.shape}")
        if self.range_m is not None:
            near, far = self.range_m
            with np.errstate(invalid="ignore"):
                depth[(depth < near) | (depth > far)] = np.nan
        if self.grazing_deg is not None:
            depth[grazing_mask(rendered, self.grazing_deg)] = np.nan
        if self.motion_artefacts and motion_px is not None:
            depth = self._motion_artefacts(depth, label, motion_px, self._rng(frame, _MOTION))
        valid = np.isfinite(depth)
        if self.noise_mm > 0:
            index = np.flatnonzero(valid)
            z = depth.reshape(-1)[index]
            sigma = self.noise_mm * 1e-3 * (z / self.noise_ref_m) ** 2
            depth.reshape(-1)[index] = z + sigma * self._noise_window(depth.size, frame, _NOISE)[index]
        if self.quantise_mm > 0:
            q = self.quantise_mm * 1e-3
            depth[valid] = np.round(depth[valid] / q) * q
        return depth

    def apply_color(self, color, frame: int = 0, mask=None) -> np.ndarray:
        """(H, W, 3) uint8 -> (H, W, 3) uint8 with Gaussian noise of ``color_noise`` levels.

        mask : optional (H, W) bool, the pixels that get noise (the synthetic
            captures pass the rendered surfaces: their background is an empty
            void of one colour, and noise there would only inflate the files).
        """
        color = np.asarray(color)
        if color.ndim != 3 or color.shape[2] != 3:
            raise InvalidInputError(f"color image must be (H, W, 3), not {color.shape}")
        if self.color_noise <= 0:
            return color.astype(np.uint8, copy=True)
        n = color.size
        noise = self._noise_window(n, frame, _COLOR, integer_sigma=self.color_noise).reshape(color.shape)
        if mask is None:
            noisy = color.astype(np.int16) + noise
            return np.clip(noisy, 0, 255).astype(np.uint8)
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != color.shape[:2]:
            raise InvalidInputError(f"color noise mask {mask.shape} must match the image {color.shape[:2]}")
        out = color.astype(np.uint8, copy=True)
        out[mask] = np.clip(color[mask].astype(np.int16) + noise[mask], 0, 255).astype(np.uint8)
        return out

    def _noise_window(self, n: int, frame: int, step: int, integer_sigma: float | None = None) -> np.ndarray:
        """(n,) standard normal noise of one frame: a window, at a random offset per frame, of a
        long sequence drawn once per seed, image size and step (integer noise of sigma
        ``integer_sigma`` when given). Pixel i always takes element offset + i, so which
        pixels have data does not change the others' noise."""
        key = (n, step, integer_sigma)
        table = self._tables.get(key)
        if table is None:
            g = np.random.default_rng([self.seed & 0xFFFFFFFF, 0, step, n])
            table = g.standard_normal(n + _NOISE_OFFSETS, dtype=np.float32)
            if integer_sigma is not None:
                # adding integer noise to integer colours equals rounding after adding
                table = np.rint(table * integer_sigma).astype(np.int16)
            self._tables[key] = table
        offset = int(self._rng(frame, step).integers(_NOISE_OFFSETS))
        return table[offset:offset + n]

    def moving_edges(self, depth, label, motion_px) -> np.ndarray:
        """(H, W) bool: silhouette pixels of the hit surfaces that move faster than the threshold."""
        return silhouette_edges(depth, label, self.edge_jump_m) & (motion_px > self.motion_threshold_px)

    def _motion_artefacts(self, depth, label, motion_px, rng) -> np.ndarray:
        seeds = self.moving_edges(depth, label, motion_px)
        if not seeds.any():
            return depth
        from scipy.ndimage import distance_transform_edt

        h, w = depth.shape
        margin = int(np.ceil(self.motion_band_max_px)) + 1
        rows, cols = np.nonzero(seeds)
        r0, r1 = max(rows.min() - margin, 0), min(rows.max() + margin + 1, h)
        c0, c1 = max(cols.min() - margin, 0), min(cols.max() + margin + 1, w)
        crop = (slice(r0, r1), slice(c0, c1))
        dist, (iy, ix) = distance_transform_edt(~seeds[crop], return_indices=True)
        edge_motion = motion_px[crop][iy, ix]
        band = np.minimum(self.motion_band * edge_motion, self.motion_band_max_px)
        inside = dist <= band
        if not inside.any():
            return depth
        sub = depth[crop]                      # a view: written through
        sub_label = label[crop]
        edge_depth = depth[crop][iy, ix]
        edge_label = sub_label[iy, ix]
        with np.errstate(invalid="ignore"):
            same = (sub_label == edge_label) & ~(sub > edge_depth + self.edge_jump_m)
        own = inside & same & np.isfinite(sub)
        other = inside & ~same
        n_own, n_other = int(own.sum()), int(other.sum())
        draw_own = rng.random(n_own)
        err_own = rng.standard_normal(n_own).astype(np.float32)
        draw_other = rng.random(n_other)
        err_other = np.abs(rng.standard_normal(n_other)).astype(np.float32)
        # corrupted pixels of the moving surface: dropped, or a large error
        m_own = edge_motion[own]
        values = sub[own] + err_own * (self.motion_error_mm * 1e-3 * m_own)
        values[draw_own < self.motion_drop] = np.nan
        sub[own] = values
        # beside the edge: sometimes a spurious depth just behind the moving surface
        spill = draw_other < self.motion_spill
        m_other = edge_motion[other]
        values = sub[other]
        values[spill] = (edge_depth[other] + err_other * (self.motion_error_mm * 1e-3 * m_other))[spill]
        sub[other] = values
        return depth


#: named parameter sets for ``SensorModel.from_spec`` (overrides of the defaults)
SENSOR_PRESETS = {
    "default": {},
    "none": dict(noise_mm=0.0, quantise_mm=0.0, grazing_deg=None, motion_artefacts=False,
                 range_m=None, color_noise=0.0),
    "clean": dict(noise_mm=0.0, grazing_deg=None, motion_artefacts=False, color_noise=0.0),
    "high": dict(noise_mm=2.0, grazing_deg=70.0, motion_band=0.8, color_noise=3.0),
}


def _parse_value(key: str, text: str):
    t = text.lower()
    if key == "motion_artefacts":
        if t in ("on", "true", "yes", "1"):
            return True
        if t in ("off", "false", "no", "0"):
            return False
        raise InvalidInputError(f"sensor option motion_artefacts={text!r}: use on or off")
    if key in ("grazing_deg", "range_m") and t in ("off", "none"):
        return None
    if key == "range_m":
        try:
            near, far = (float(x) for x in t.split(".."))
        except ValueError:
            raise InvalidInputError(f"sensor option range_m={text!r}: use NEAR..FAR in metres, e.g. 0.3..4") from None
        return (near, far)
    try:
        return float(t)
    except ValueError:
        raise InvalidInputError(f"sensor option {key}={text!r}: expected a number") from None


def silhouette_edges(depth: np.ndarray, label: np.ndarray, jump_m: float = 0.01) -> np.ndarray:
    """(H, W) bool: hit pixels with a 4-neighbour that is background, of another label or
    more than ``jump_m`` deeper (the image border does not count)."""
    depth = np.asarray(depth, dtype=np.float32)
    label = np.asarray(label)
    hit = np.isfinite(depth)
    edge = np.zeros(depth.shape, dtype=bool)
    rows = np.flatnonzero(hit.any(axis=1))
    if len(rows) == 0:
        return edge
    cols = np.flatnonzero(hit.any(axis=0))
    h, w = depth.shape
    # work in the box of the hit pixels, one pixel wider
    r0, r1 = max(rows[0] - 1, 0), min(rows[-1] + 2, h)
    c0, c1 = max(cols[0] - 1, 0), min(cols[-1] + 2, w)
    d = np.where(hit[r0:r1, c0:c1], depth[r0:r1, c0:c1], np.inf)
    lab = label[r0:r1, c0:c1]
    e = np.zeros(d.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        # vertical neighbours: pixel (i, j) against (i + 1, j) and the reverse
        diff = lab[1:] != lab[:-1]
        e[:-1] |= diff | (d[1:] > d[:-1] + jump_m)
        e[1:] |= diff | (d[:-1] > d[1:] + jump_m)
        diff = lab[:, 1:] != lab[:, :-1]
        e[:, :-1] |= diff | (d[:, 1:] > d[:, :-1] + jump_m)
        e[:, 1:] |= diff | (d[:, :-1] > d[:, 1:] + jump_m)
    edge[r0:r1, c0:c1] = e
    return edge & hit


def grazing_mask(rendered, grazing_deg: float) -> np.ndarray:
    """(H, W) bool: hit pixels whose normal is more than ``grazing_deg`` from the viewing ray."""
    depth = np.asarray(rendered.depth)
    index = np.flatnonzero(np.isfinite(depth))
    cos = incidence_cos(rendered, index)
    out = np.zeros(depth.size, dtype=bool)
    out[index] = cos < np.cos(np.radians(grazing_deg))
    return out.reshape(depth.shape)


def incidence_cos(rendered, index=None) -> np.ndarray:
    """|cosine| of the angle between each pixel's normal and its viewing ray: (H, W), or (n,)
    for the flat pixel indices ``index``.

    The rays are ``rendered.view_dirs`` (unit, camera frame); without them
    the optical axis (0, 0, 1) stands in for every pixel's ray.
    """
    normals = np.asarray(rendered.normals, dtype=np.float32)
    shape = normals.shape[:2]
    normals = normals.reshape(-1, 3)
    dirs = getattr(rendered, "view_dirs", None)
    if index is not None:
        normals = normals[index]
    if dirs is None:
        cos = np.abs(normals[:, 2])
    else:
        dirs = np.asarray(dirs, dtype=np.float32).reshape(-1, 3)
        if index is not None:
            dirs = dirs[index]
        cos = np.abs(np.einsum("ij,ij->i", normals, dirs))
    return cos if index is not None else cos.reshape(shape)
