"""Measured data: the file contract of docs/formats/measurement.md (CSV + optional JSON sidecar).

``load(path)`` validates and refuses a file that breaks the contract with a message naming
the file, the line or column and the problem; nothing is dropped or resampled silently.
``Measurement.save(path)`` writes both files atomically. ``from_trajectory`` turns any
engine's run into a measurement (the basis of virtual experiments).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field, replace
from decimal import Decimal
from pathlib import Path
from typing import NoReturn

import numpy as np

from deltabench.engines.model.geometry import Geometry
from deltabench.files import atomic_stream, atomic_write_json
from deltabench.formats import FormatError, check_format, kind

from . import log_timing

REQUIRED = ("t", "q1", "q2", "q3", "tau1", "tau2", "tau3")
OPTIONAL_GROUPS = {"qd": ("qd1", "qd2", "qd3"), "qref": ("qref1", "qref2", "qref3"), "xyz": ("x", "y", "z")}
MIN_SAMPLES = 10  # "fewer than a handful of samples" is refused
SIDECAR_KEYS = {"format", "robot", "sample_rate_hz", "encoder_counts_per_rev", "controller", "payload_kg", "notes",
                "geometry", "robot_id", "start_time"}  # deltabench's additions: geometry, and a fleet's id and date


class MeasurementError(ValueError):
    """A data file that breaks the contract: names the file, where, and what."""


@dataclass
class Measurement:
    path: str
    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    qd: np.ndarray | None = None
    qref: np.ndarray | None = None
    xyz: np.ndarray | None = None
    extra: dict = field(default_factory=dict)  # other columns: kept, ignored
    meta: dict = field(default_factory=dict)  # the sidecar
    notes: list = field(default_factory=list)  # what loading noticed or converted (recorded in outputs)
    # the first time stamp as logged (s): ``t`` is relative to it, so a log stamped in Unix-epoch
    # seconds fits exactly as the same log stamped from 0 (float64 holds 1.7e9 s to 2.4e-7 s,
    # a 2.4e-4 jitter on a 1 ms step that the spline's second derivative would amplify)
    t0: str = "0"

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def sample_rate_hz(self) -> float:
        return float(self.meta.get("sample_rate_hz") or 1.0 / np.median(np.diff(self.t)))

    @property
    def controller(self) -> dict | None:
        return self.meta.get("controller")

    def columns(self) -> dict:
        cols = {"t": self.t}
        for i in range(3):
            cols[f"q{i + 1}"] = self.q[:, i]
        for i in range(3):
            cols[f"tau{i + 1}"] = self.tau[:, i]
        for key, names in OPTIONAL_GROUPS.items():
            arr = getattr(self, key)
            if arr is not None:
                for i, nm in enumerate(names):
                    cols[nm] = arr[:, i]
        cols.update(self.extra)
        return cols

    def sliced(self, rows: slice, path: str, notes: list | None = None) -> "Measurement":
        """The samples ``rows`` as a measurement of their own (same sidecar), named ``path``."""
        def cut(a):
            return None if a is None else a[rows]

        return replace(self, path=path, t=self.t[rows], q=self.q[rows], tau=self.tau[rows],
                       extra={n: v[rows] for n, v in self.extra.items()}, meta=dict(self.meta),
                       notes=list(self.notes if notes is None else notes), qd=cut(self.qd), qref=cut(self.qref),
                       xyz=cut(self.xyz))

    def window(self, t_end: float, label: str | None = None) -> "Measurement":
        """The samples with t - t[0] <= t_end (a shorter experiment, same sidecar)."""
        k = int(np.searchsorted(self.t - self.t[0], t_end + 1e-12, side="right"))
        if k < MIN_SAMPLES:
            raise MeasurementError(f"{self.path}: a window of {t_end} s keeps {k} samples; at least "
                                   f"{MIN_SAMPLES} are needed")
        return self.sliced(slice(0, k), label or f"{self.path}[0:{t_end:g} s]")

    def segments(self) -> list["Measurement"]:
        """The gap-free stretches (estimation/log_timing.py), each a measurement of its own;
        one shorter than MIN_SAMPLES is dropped, and said in the notes of the others."""
        parts = log_timing.runs(self.t)
        if len(parts) == 1:
            return [self]
        keep = [r for r in parts if r.stop - r.start >= MIN_SAMPLES]
        if not keep:
            raise MeasurementError(f"{self.path}: column 't': gaps leave no segment of {MIN_SAMPLES} samples")
        dropped = [f"{self.t[r.start]:.6g}-{self.t[r.stop - 1]:.6g} s" for r in parts if r not in keep]
        notes = self.notes + ([f"segments too short to fit dropped: {', '.join(dropped)}"] if dropped else [])
        return [self.sliced(r, f"{self.path}[segment {i + 1}/{len(keep)}: {self.t[r.start]:.6g}-"
                               f"{self.t[r.stop - 1]:.6g} s]", notes)
                for i, r in enumerate(keep)]

    def save(self, path) -> dict:
        """Write ``stem.csv`` and ``stem.json`` (atomically)."""
        path = Path(path).with_suffix(".csv")
        cols = self.columns()
        values = list(cols.values())
        # streamed in blocks of rows: an hour at 1 kHz is 3.6 million rows, whose text held
        # whole took longer than the data
        with atomic_stream(path) as f:
            f.write(",".join(cols) + "\n")
            for a in range(0, len(values[0]), SAVE_BLOCK):
                block = np.column_stack([v[a:a + SAVE_BLOCK] for v in values])
                f.write("".join(",".join(f"{x:.17g}" for x in row) + "\n" for row in block))
        out = {"csv": path}
        if self.meta:
            out["json"] = atomic_write_json(path.with_suffix(".json"), self.meta, "measurement")
        return out


def _fail(path, where, what) -> NoReturn:
    raise MeasurementError(f"{path}: {where}: {what}")


def require_geometry(m: "Measurement", geometry: Geometry) -> None:
    """Refuse a file whose sidecar says it was logged on a robot of another geometry."""
    geo = m.meta.get("geometry")
    if geo is None:
        return
    logged = Geometry.from_dict(geo, f"{m.path}: field geometry")
    if logged != geometry:
        diff = logged.differences(geometry, "{key} {mine} in the file, {theirs} in the model")
        raise MeasurementError(f"{Path(m.path).with_suffix('.json')}: field 'geometry': the file was logged on a "
                               f"robot of another geometry than the model's ({diff})")


SAVE_BLOCK = 10_000  # rows per block of a saved CSV

MAX_GAIN = 1e7  # N m/rad or N m s/rad: a D3S-800 drive runs kp ~ 4e3; 1e7 would need a 1 us sample
CONTROLLER_TYPES = ("pd",)  # what a replay (and the ZOH timing of IDIM) knows how to model
FILTER_TYPES = ("lowpass1",)


def _number(side, key, v, positive=True, integer=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        _fail(side, f"field '{key}'", f"must be a finite number, got {v!r}")
    if integer and int(v) != v:
        _fail(side, f"field '{key}'", f"must be a whole number, got {v!r}")
    if positive and not v > 0:
        _fail(side, f"field '{key}'", f"must be positive, got {v!r}")
    return v


def read_sidecar(csv_path: Path, notes: list | None = None) -> dict:
    """The JSON sidecar, validated field by field against docs/formats/measurement.md; an unknown
    field is reported once in ``notes``, not refused."""
    side = csv_path.with_suffix(".json")
    if not side.exists():
        return {}
    try:
        meta = json.loads(side.read_text(encoding="utf-8-sig"))
    except json.JSONDecodeError as exc:
        _fail(side, f"line {exc.lineno}", f"not valid JSON ({exc.msg})")
    except (OSError, UnicodeDecodeError) as exc:
        _fail(side, "file", f"cannot read: {exc}")
    if not isinstance(meta, dict):
        _fail(side, "top level", "must be a JSON object")
    other = kind(meta)
    if other is not None and other != "measurement":  # e.g. what `simulate` writes beside its CSV
        if notes is not None:
            notes.append(f"{side.name} is a deltabench.{other} file, not a measurement sidecar: read without one")
        return {}
    try:  # every sidecar key is optional, the format key too (a logger's own sidecar)
        check_format(meta, "measurement", str(side), required=False)
    except FormatError as exc:
        raise MeasurementError(str(exc)) from None
    unknown = sorted(set(meta) - SIDECAR_KEYS)
    if unknown and notes is not None:
        notes.append(f"{side}: fields {unknown} are not in the contract and were ignored")
    if meta.get("sample_rate_hz") is not None:
        _number(side, "sample_rate_hz", meta["sample_rate_hz"])
    if meta.get("encoder_counts_per_rev") is not None:
        _number(side, "encoder_counts_per_rev", meta["encoder_counts_per_rev"], integer=True)
    if meta.get("payload_kg") is not None:
        _number(side, "payload_kg", meta["payload_kg"], positive=False)
        if meta["payload_kg"] < 0:
            _fail(side, "field 'payload_kg'", f"must not be negative, got {meta['payload_kg']!r}")
    if meta.get("geometry") is not None:
        try:
            Geometry.from_dict(meta["geometry"] if isinstance(meta["geometry"], dict) else {},
                               f"{side}: field geometry")
        except ValueError as exc:
            raise MeasurementError(str(exc)) from None
    for key in ("robot", "notes", "robot_id", "start_time"):
        if meta.get(key) is not None and not isinstance(meta[key], str):
            _fail(side, f"field '{key}'", f"must be text, got {meta[key]!r}")
    ctrl = meta.get("controller")
    if ctrl is not None:
        if not isinstance(ctrl, dict) or "type" not in ctrl:
            _fail(side, "field 'controller'", "must be an object with a 'type'")
        if ctrl["type"] not in CONTROLLER_TYPES:
            _fail(side, "field 'controller.type'", f"unknown controller {ctrl['type']!r} (known: "
                  f"{', '.join(CONTROLLER_TYPES)}); a drive the replay cannot reproduce would bias the estimate")
        for key in ("kp", "kd"):
            v = ctrl.get(key)
            if not (isinstance(v, list) and len(v) == 3):
                _fail(side, f"field 'controller.{key}'", f"must be a list of 3 numbers, got {v!r}")
            for k, x in enumerate(v):
                _number(side, f"controller.{key}[{k}]", x, positive=key == "kp")
                if x < 0:
                    _fail(side, f"field 'controller.{key}[{k}]'", f"must not be negative, got {x!r}")
                if x > MAX_GAIN:
                    _fail(side, f"field 'controller.{key}[{k}]'", f"{x!r} is not a drive's gain (above {MAX_GAIN:g}: "
                          "units of counts, or a typo?)")
        if ctrl.get("rate_hz") is not None:
            _number(side, "controller.rate_hz", ctrl["rate_hz"])
        vf = ctrl.get("velocity_filter")
        if vf is not None:
            if not isinstance(vf, dict):
                _fail(side, "field 'controller.velocity_filter'", f"must be an object with 'type' and 'cutoff_hz', "
                      f"got {vf!r}")
            if vf.get("type") not in FILTER_TYPES:
                _fail(side, "field 'controller.velocity_filter.type'",
                      f"unknown filter {vf.get('type')!r} (known: {', '.join(FILTER_TYPES)})")
            _number(side, "controller.velocity_filter.cutoff_hz", vf.get("cutoff_hz"))
        if meta.get("sample_rate_hz") is None:
            _fail(side, "field 'sample_rate_hz'", "a 'pd' controller needs the drive's sample rate")
        if vf is not None and not vf["cutoff_hz"] < 0.5 * float(ctrl.get("rate_hz") or meta["sample_rate_hz"]):
            _fail(side, "field 'controller.velocity_filter.cutoff_hz'",
                  f"{vf['cutoff_hz']} Hz is not below the drive's Nyquist rate")
    return meta


ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
TORQUE_UNITS = {"Nm": 1.0, "mNm": 1e-3, "kNm": 1e3}


READ_BLOCK = 100_000  # data lines parsed at once: numpy's parser on a block, Python's where it fails


def _parse_line(path: Path, lineno: int, fields: list, header: list) -> list:
    """One data line's values, each a finite number, or the refusal naming the line and column."""
    if len(fields) != len(header):
        _fail(path, f"line {lineno}", f"{len(fields)} values for {len(header)} columns")
    vals = []
    for name, raw in zip(header, fields):
        try:
            v = float(raw)
        except ValueError:
            _fail(path, f"line {lineno}, column '{name}'", f"{raw.strip()!r} is not a number")
        if not math.isfinite(v):
            _fail(path, f"line {lineno}, column '{name}'", f"non-finite value {raw.strip()!r}")
        vals.append(v)
    return vals


def _parse_block(path: Path, block: list, header: list) -> np.ndarray:
    """(len(block), columns) values of the data lines ``block`` [(line number, text)]: numpy's
    parser, and where it refuses a line or reads a non-finite value, the csv module line by line,
    which names the first bad line as the reader always has."""
    try:
        data = np.loadtxt([text for _, text in block], delimiter=",", dtype=float, ndmin=2)
        if data.shape[1] == len(header) and np.isfinite(data).all():
            return data
    except ValueError:
        pass
    return np.array([_parse_line(path, n, next(csv.reader([text])), header) for n, text in block], dtype=float)


def _read_rows(path: Path, rename: dict):
    """The header (columns renamed), its line number, the values (rows, columns) of every data
    row of a CSV file, each checked to be a finite number, the line number of each row, and the
    time column's text when the first stamp is not zero (epoch stamps, taken in decimal). Read
    line by line and parsed in blocks, so an hour of 1 kHz data never sits in memory as text."""
    blocks, lines, stamps = [], [], []
    header, header_line, t_col, block = None, None, 0, []
    epoch = None
    try:
        with path.open(encoding="utf-8-sig", newline="") as fh:  # a byte-order mark is not part of the header
            for lineno, line in enumerate(fh, start=1):
                line = line.rstrip("\r\n")
                if not line.strip() or line.lstrip().startswith("#"):
                    continue
                if header is None:
                    fields = next(csv.reader([line]))
                    header = [rename.get(h.strip(), h.strip()) for h in fields]
                    header_line = lineno
                    dup = {h for h in header if header.count(h) > 1}
                    if dup:
                        _fail(path, f"line {lineno} (header)", f"duplicate column(s) {sorted(dup)}")
                    missing = [c for c in REQUIRED if c not in header]
                    if missing:
                        _fail(path, f"line {lineno} (header)", f"missing required column(s) {missing}")
                    t_col = header.index("t")
                    continue
                if epoch is None:  # the first stamp decides whether the stamps' text is kept
                    first = next(csv.reader([line]))
                    _parse_line(path, lineno, first, header)
                    epoch = float(first[t_col]) != 0.0
                if epoch:
                    stamps.append(next(csv.reader([line]))[t_col])
                block.append((lineno, line))
                lines.append(lineno)
                if len(block) == READ_BLOCK:
                    blocks.append(_parse_block(path, block, header))
                    block = []
    except (OSError, UnicodeDecodeError) as exc:
        raise MeasurementError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if block and header is not None:  # data lines come after the header
        blocks.append(_parse_block(path, block, header))
    data = np.concatenate(blocks) if blocks else np.zeros((0, len(header or ())))
    return header, header_line, data, np.array(lines, dtype=np.int64), stamps


def _stamps_of(path: Path, t_col: int, wanted) -> list[str]:
    """The time column's text on the lines ``wanted`` (what a refusal quotes when the stamps'
    text was not kept)."""
    wanted = [int(n) for n in wanted]
    out: dict[int, str] = {}
    with path.open(encoding="utf-8-sig", newline="") as fh:
        for lineno, line in enumerate(fh, start=1):
            if lineno in wanted:
                out[lineno] = next(csv.reader([line.rstrip("\r\n")]))[t_col]
            if lineno >= max(wanted):
                break
    return [out[n] for n in wanted]


def _relative_time(stamps: list[str], parsed: np.ndarray) -> tuple[np.ndarray, str]:
    """Time since the first stamp, each difference taken in decimal on the logged text, so
    epoch stamps lose nothing (a log stamped from 0 is returned as parsed, and its text was
    not kept); and that stamp."""
    if not stamps:
        return parsed, "0"
    first = stamps[0].strip()
    origin = Decimal(first)
    return np.array([float(Decimal(s.strip()) - origin) for s in stamps]), first


def load(path, angle_unit: str = "rad", torque_unit: str = "Nm", columns: dict | None = None) -> Measurement:
    """Read and validate one measurement (CSV and its sidecar, if any). A log in other units
    or with other column names says so: ``angle_unit`` (rad, deg), ``torque_unit`` (Nm, mNm,
    kNm) and ``columns`` {contract name: name in the file}; every conversion is recorded in
    the measurement's notes."""
    path = Path(path)
    if path.suffix == ".json":
        path = path.with_suffix(".csv")
    if angle_unit not in ANGLE_UNITS:
        raise MeasurementError(f"angle unit {angle_unit!r}: use one of {', '.join(ANGLE_UNITS)}")
    if torque_unit not in TORQUE_UNITS:
        raise MeasurementError(f"torque unit {torque_unit!r}: use one of {', '.join(TORQUE_UNITS)}")
    rename = {v: k for k, v in (columns or {}).items()}
    header, header_line, data, lines, stamps = _read_rows(path, rename)
    if header is None:
        _fail(path, "line 1", "no header line")
    if len(lines) < MIN_SAMPLES:
        _fail(path, f"after line {header_line}", f"{len(lines)} samples; at least {MIN_SAMPLES} are needed")
    col = {h: data[:, k] for k, h in enumerate(header)}
    t, t0 = _relative_time(stamps, col["t"])
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        before, after = (stamps[k - 1], stamps[k]) if stamps else _stamps_of(path, header.index("t"),
                                                                             lines[k - 1:k + 1])
        _fail(path, f"line {lines[k]}, column 't'", f"time not strictly increasing ({before.strip()} then "
              f"{after.strip()})")
    notes: list[str] = []
    if t0 != "0":
        notes.append(f"time taken relative to the first stamp, t = {t0} s (line {lines[0]})")
    t, notes = _timing(t, lines, notes)
    meta = read_sidecar(path, notes)
    rate = meta.get("sample_rate_hz")
    if rate is not None:
        k, off = log_timing.worst_step(t, rate)
        if off > log_timing.RATE_TOLERANCE:
            _fail(path.with_suffix(".json"), "field 'sample_rate_hz'",
                  f"{rate} Hz does not match the time column (step {t[k + 1] - t[k]:.6g} s at line {lines[k + 1]})")
    groups: dict[str, np.ndarray | None] = {}
    for key, names in OPTIONAL_GROUPS.items():
        present = [n for n in names if n in col]
        if present and len(present) != 3:
            _fail(path, f"line {header_line} (header)", f"columns {names} must come together, found {present}")
        groups[key] = np.column_stack([col[n] for n in names]) if present else None
    known = set(REQUIRED) | {n for names in OPTIONAL_GROUPS.values() for n in names}
    extra = {h: col[h] for h in header if h not in known}
    if rename:
        notes.append(f"columns renamed: {', '.join(f'{v} -> {k}' for k, v in (columns or {}).items())}")
    ka, kt = ANGLE_UNITS[angle_unit], TORQUE_UNITS[torque_unit]
    q = np.column_stack([col[f"q{i}"] for i in (1, 2, 3)]) * ka
    notes += _unwrapped(q, lines)
    if ka != 1.0:
        for key in ("qd", "qref"):
            g = groups[key]
            if g is not None:
                groups[key] = g * ka
        notes.append(f"angles converted from {angle_unit} to rad (x {ka:.9g})")
    if kt != 1.0:
        notes.append(f"torques converted from {torque_unit} to N m (x {kt:g})")
    return Measurement(path=str(path), t=t, q=q,
                       tau=np.column_stack([col[f"tau{i}"] for i in (1, 2, 3)]) * kt, extra=extra, meta=meta,
                       notes=notes, t0=t0, **groups)


def _timing(t: np.ndarray, lines, notes: list) -> tuple[np.ndarray, list]:
    """Jittered stamps put on their uniform grid and gaps found (estimation/log_timing.py),
    each said in the notes with its lines."""
    t, worst = log_timing.restamped(t)
    if worst:
        notes = [*notes, f"time stamps jitter by up to {1e3 * worst:.3g} ms: put on the uniform grid through "
                         f"them (within {log_timing.JITTER_STEPS:g} of a step; the samples are as logged)"]
    for k in log_timing.gaps(t):
        notes = [*notes, f"a gap of {t[k + 1] - t[k]:.6g} s between lines {lines[k]} and {lines[k + 1]}: "
                         "the file is split there into segments, each fitted as an experiment of its own"]
    return t, notes


def _unwrapped(q: np.ndarray, lines) -> list[str]:
    """Unwrap, in place, an encoder that wraps (a step of more than pi between two samples: a
    delta's arm moves a few milliradians per sample), and say where."""
    notes = []
    for i in range(3):
        jumps = np.flatnonzero(np.abs(np.diff(q[:, i])) > math.pi)
        if jumps.size:
            q[:, i] = np.unwrap(q[:, i])
            where = ", ".join(f"line {lines[k + 1]}" for k in jumps[:3]) + (" ..." if jumps.size > 3 else "")
            notes.append(f"q{i + 1} wraps {jumps.size} time(s) ({where}): unwrapped by whole turns")
    return notes


def channel_noise(meas: Measurement) -> np.ndarray:
    """Noise of the six logged channels from the data alone: the encoder's quantisation
    (count / sqrt 12, or 1e-5 rad without a count) and the torque's content above a tenth of
    the sample rate (at least 1e-3 N m)."""
    from scipy import signal

    counts = meas.meta.get("encoder_counts_per_rev")
    sq = 2 * np.pi / counts / np.sqrt(12) if counts else 1e-5
    sos = signal.butter(4, 0.1 * meas.sample_rate_hz, fs=meas.sample_rate_hz, output="sos")
    jitter = meas.tau - signal.sosfiltfilt(sos, meas.tau, axis=0)
    st = np.maximum(np.sqrt(np.mean(jitter**2, axis=0)), 1e-3)
    return np.concatenate([[sq] * 3, st])


def lowpassed_noise_floor(meas: Measurement, cutoff_hz: float) -> float:
    """The rms torque noise left after a low-pass at cutoff_hz: the torque's power spectral
    density in the octave above the cutoff (Welch), where the fits treat everything as noise,
    taken as flat across the pass band. Not the whole content above a tenth of the sample rate
    taken as white: most of that is the drive's answer to encoder quantisation, at hundreds of
    Hz, and it put the floor at 0.13 N m on a clean 4 s log whose fit reached 0.033 N m (the
    band gives 0.042), so a fit that never left its prior (0.93 N m) passed as converged."""
    from scipy import signal

    fs = meas.sample_rate_hz
    top = min(2.0 * cutoff_hz, 0.5 * fs)
    if cutoff_hz >= 0.45 * fs or len(meas.t) < 64:  # no band above the cutoff: all content taken as white
        st = channel_noise(meas)[3:]
        return float(np.sqrt(np.mean(st**2)) * np.sqrt(min(1.0, 2.0 * cutoff_hz / fs)))
    f, psd = signal.welch(meas.tau, fs=fs, nperseg=min(len(meas.t), 1024), axis=0)
    band = (f >= cutoff_hz) & (f <= top)
    if not band.any():
        band = f >= cutoff_hz
    return float(np.sqrt(np.mean(psd[band].mean(axis=0)) * cutoff_hz))


def load_many(paths, **options) -> list[Measurement]:
    """Several files forming one estimation; each is validated on its own (options: load), and
    a file with gaps gives its segments."""
    out = [seg for p in paths for seg in load(p, **options).segments()]
    if not out:
        raise MeasurementError("no measurement files given")
    return out


def from_trajectory(traj, meta: dict | None = None, path: str = "") -> Measurement:
    """A measurement of the contract from any engine's trajectory: angles, velocities and
    torques at the samples, the reference and the drive settings when the run had them."""
    drive = traj.scenario.get("drive", {})
    meta = dict(meta or {})
    meta.setdefault("robot", "D3S-800")
    rate = 1.0 / float(np.median(np.diff(traj.t)))
    meta.setdefault("sample_rate_hz", round(rate, 9))
    if drive.get("type") == "pd":
        per_joint = lambda g: list(g) if isinstance(g, (list, tuple)) else [g] * 3  # noqa: E731
        meta.setdefault("controller", {"type": "pd", "kp": per_joint(drive["kp"]), "kd": per_joint(drive["kd"]),
                                       **({"velocity_filter": drive["velocity_filter"]}
                                          if drive.get("velocity_filter") else {})})
    return Measurement(path=path, t=traj.t.copy(), q=traj.q.copy(), tau=traj.tau.copy(), qd=traj.qd.copy(),
                       xyz=traj.platform.copy(), meta=meta)
