"""RF measurement files: the CSV format, its strict loader and writer, Table 4 statistics.

The format (docs/rf.md has the full description, so that a lab can bring its own campaign):

    # darwin-rf-campaign: 1
    # layout: S2
    # freq_ghz: ap1=5.0 ap2=5.01
    # bandwidth_mhz: ap1=10.0 ap2=10.0
    # units: x_m, y_m in metres (scenario frame); snr_db in dB
    # ... any other '# key: value' lines (grid, samples, source, seed) are kept as metadata
    ap_id,x_m,y_m,sample,snr_db
    ap1,-2.5,-1.5,0,9.871
    ...

One row per (AP, grid point, sample): the paper's campaign (Sec. 5.1) is 2 APs x 77 points x 120
samples = 18,480 rows. The CSV is the source of truth; a clean file is parsed vectorised (~10 ms
for the paper's campaign, seconds for a 5.9 M-row warehouse campaign), so there is no binary cache. This module is the only I/O in the RF part of `twin/` (the loader and the writer).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from twin.scenario import Scenario

FORMAT_VERSION = "1"
COLUMNS = ("ap_id", "x_m", "y_m", "sample", "snr_db")
SNR_PLAUSIBLE_DB = (-20.0, 60.0)  # outside this a value is a unit or logging error, not a channel
_GRID_TOL_M = 1e-6


class RfDataError(ValueError):
    """A measurement file is invalid: names the file, the line (0 when not tied to one) and the cause."""

    def __init__(self, path: str | Path, line: int, cause: str):
        self.path = str(path)
        self.line = line
        self.cause = cause
        where = f"{self.path}:{line}" if line else self.path
        super().__init__(f"{where}: {cause}")


@dataclass(frozen=True)
class RadioMap:
    """SNR samples on a regular grid: samples_db[ap, ix, iy, k] at (xs_m[ix], ys_m[iy])."""

    xs_m: np.ndarray
    ys_m: np.ndarray
    ap_ids: tuple[str, ...]
    samples_db: np.ndarray  # (n_ap, nx, ny, n_samples)
    meta: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n_ap, nx, ny, n_s = self.samples_db.shape
        if (n_ap, nx, ny) != (len(self.ap_ids), self.xs_m.size, self.ys_m.size) or n_s < 1:
            raise ValueError(
                f"samples_db shape {self.samples_db.shape} does not match "
                f"{len(self.ap_ids)} APs x {self.xs_m.size} x {self.ys_m.size} points"
            )

    @property
    def n_samples(self) -> int:
        return int(self.samples_db.shape[3])

    @property
    def spacing_m(self) -> float:
        if self.xs_m.size > 1:
            return float(self.xs_m[1] - self.xs_m[0])
        return float(self.ys_m[1] - self.ys_m[0]) if self.ys_m.size > 1 else 0.0

    @property
    def mean_db(self) -> np.ndarray:
        """Per-point mean over the samples, (n_ap, nx, ny)."""
        return self.samples_db.mean(axis=3)

    @classmethod
    def from_csv(cls, path: str | Path, scenario: Scenario | None = None) -> RadioMap:
        return load_csv(path, scenario)

    @classmethod
    def from_model(
        cls,
        scenario: Scenario,
        obstacles: Sequence | None = None,
        rng: np.random.Generator | None = None,
        n_samples: int = 120,
    ) -> RadioMap:
        """The propagation model's map (twin.rf) with temporal fading drawn from `rng`.

        Without `rng` every sample equals the mean (a deterministic map).
        """
        from twin import rf

        params = rf.PropagationParams()
        xs_m, ys_m, mean_db = rf.mean_snr_map_db(scenario, obstacles, params)
        samples = np.repeat(mean_db[..., None], n_samples, axis=3)
        if rng is not None:
            std = params.fading_std_db / rf.expected_sample_std_factor(n_samples, params.fading_rho)
            samples = samples + rf.fading_db(mean_db.shape, n_samples, std, params.fading_rho, rng)
        ap_ids = tuple(a.id for a in scenario.aps)
        return cls(xs_m, ys_m, ap_ids, samples, {"layout": scenario.name, "source": "propagation model"})


@dataclass(frozen=True)
class ApStats:
    """Table 4 statistics of one AP (docs/rf.md gives the reading of each column)."""

    mean: float  # mean over all points and samples
    std: float  # per-point std over the samples (ddof=1), averaged over points
    min: float  # minimum over points of the per-point mean
    max: float  # maximum over points of the per-point mean

    def as_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "std": self.std, "min": self.min, "max": self.max}


def table4_stats(radio_map: RadioMap) -> dict[str, ApStats]:
    """Per-AP statistics in the reading of Table 4 (Sec. 5.1)."""
    out: dict[str, ApStats] = {}
    ddof = 1 if radio_map.n_samples > 1 else 0
    for i, ap_id in enumerate(radio_map.ap_ids):
        s = radio_map.samples_db[i]
        per_point = s.mean(axis=2)
        out[ap_id] = ApStats(
            mean=float(s.mean()),
            std=float(s.std(axis=2, ddof=ddof).mean()),
            min=float(per_point.min()),
            max=float(per_point.max()),
        )
    return out


# Table 4 of the paper (Sec. 5.1): SNR statistics of the four measured layouts, (AP1, AP2), dB.
PAPER_TABLE4: Mapping[str, Mapping[str, ApStats]] = MappingProxyType(
    {
        "S1": MappingProxyType(
            {"ap1": ApStats(11.47, 0.05, 5.32, 19.94), "ap2": ApStats(12.02, 0.06, 6.18, 18.33)}
        ),
        "S2": MappingProxyType(
            {"ap1": ApStats(11.52, 0.06, 4.66, 23.16), "ap2": ApStats(11.90, 0.04, 4.74, 21.38)}
        ),
        "S3": MappingProxyType(
            {"ap1": ApStats(10.86, 0.05, 4.52, 24.15), "ap2": ApStats(11.59, 0.041, 6.29, 21.61)}
        ),
        "S4": MappingProxyType(
            {"ap1": ApStats(11.12, 0.06, 5.52, 19.78), "ap2": ApStats(11.97, 0.04, 5.17, 20.86)}
        ),
    }
)
# The acceptance band of the shipped campaigns, close enough to Table 4 to replay its statistics:
# |mean| <= 0.5, |min| <= 1.5, |max| <= 2 dB off Table 4, and a temporal std within [0.03, 0.08] dB.
TABLE4_TOLERANCE_DB = MappingProxyType({"mean": 0.5, "min": 1.5, "max": 2.0})
TABLE4_STD_RANGE_DB = (0.03, 0.08)


# ---------------------------------------------------------------------------------------------
# Writer


def write_csv(path: str | Path, radio_map: RadioMap, header: Mapping[str, str]) -> None:
    """Write a campaign: '# key: value' header lines, the column line, then one row per sample."""
    Path(path).write_text(format_csv(radio_map, header), encoding="utf-8")


def format_csv(radio_map: RadioMap, header: Mapping[str, str]) -> str:
    lines = [f"# darwin-rf-campaign: {FORMAT_VERSION}"]
    for key, value in header.items():
        if "\n" in f"{key}{value}" or ":" in key:
            raise ValueError(f"bad header entry {key!r}: {value!r}")
        lines.append(f"# {key}: {value}")
    lines.append(",".join(COLUMNS))
    buf = io.StringIO()
    buf.write("\n".join(lines) + "\n")
    n_s = radio_map.n_samples
    ks = [str(k) for k in range(n_s)]
    for i, ap_id in enumerate(radio_map.ap_ids):
        for ix, x in enumerate(radio_map.xs_m):
            for iy, y in enumerate(radio_map.ys_m):
                prefix = f"{ap_id},{_num(x)},{_num(y)},"
                vals = radio_map.samples_db[i, ix, iy]
                buf.write("".join(f"{prefix}{k},{v:.3f}\n" for k, v in zip(ks, vals, strict=True)))
    return buf.getvalue()


def _num(v: float) -> str:
    return f"{round(float(v), 6):g}"


# ---------------------------------------------------------------------------------------------
# Loader


def read_header(path: str | Path) -> dict[str, str]:
    """The '# key: value' metadata of a campaign file (cheap: stops at the column line)."""
    meta: dict[str, str] = {}
    p = Path(path)
    try:
        with p.open(encoding="utf-8") as fh:
            for line in fh:
                if not line.startswith("#"):
                    break
                key, sep, value = line[1:].partition(":")
                if sep:
                    meta[key.strip()] = value.strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise RfDataError(p, 0, f"cannot read: {exc}") from None
    return meta


def load_csv(path: str | Path, scenario: Scenario | None = None) -> RadioMap:
    """Load and validate a campaign file. Raises RfDataError naming the file, line and cause.

    Checks: the column line; every field parses; SNR finite and within SNR_PLAUSIBLE_DB; AP ids
    known to the scenario (when given) and every scenario AP present; points form a regular grid
    (the scenario's spacing, inside its map); the grid is complete: every AP x point x sample
    exactly once, with samples numbered 0..n-1.

    A clean file goes through a vectorised parser (numpy's C loadtxt: a 5.9 M-row warehouse
    campaign in seconds, not a minute); anything it does not accept sends the file through the
    per-line checks, which name the line and the cause.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RfDataError(p, 0, f"cannot read: {exc}") from None
    meta: dict[str, str] = {}
    head = 0  # 0-based index of the column line
    pos = 0  # offset of the current line in `text`
    while True:
        nl = text.find("\n", pos)
        line = text[pos:] if nl < 0 else text[pos:nl]
        if nl < 0 and not line:
            raise RfDataError(p, 0, f"no column line; expected {','.join(COLUMNS)!r}")
        if not (line.startswith("#") or not line.strip()):
            break
        key, sep, value = line[1:].partition(":")
        if line.startswith("#") and sep:
            meta[key.strip()] = value.strip()
        head += 1
        if nl < 0:
            raise RfDataError(p, 0, f"no column line; expected {','.join(COLUMNS)!r}")
        pos = nl + 1
    columns = tuple(c.strip() for c in line.rstrip("\r").split(","))
    if columns != COLUMNS:
        raise RfDataError(p, head + 1, f"bad column line {line!r}; expected {','.join(COLUMNS)!r}")
    if meta.get("darwin-rf-campaign", FORMAT_VERSION) != FORMAT_VERSION:
        raise RfDataError(
            p, 1, f"unsupported format version {meta['darwin-rf-campaign']!r}; known: {FORMAT_VERSION}"
        )
    body = "" if nl < 0 else text[nl + 1 :]
    del text
    fast = _parse_fast(body, scenario)
    if fast is not None:
        try:
            return _assemble(p, meta, *fast, None, scenario)
        except RfDataError:
            pass  # a duplicate or a gap: the per-line pass below names its line
    return _parse_lines(p, meta, body, head, scenario)


_NUMERIC = np.dtype([("x", "f8"), ("y", "f8"), ("k", "i8"), ("v", "f8")])


def _parse_fast(
    body: str, scenario: Scenario | None
) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(AP codes, AP names, x, y, sample, snr) of a clean data block, or None: use the slow path.

    Clean means: '\\n' line ends, no comment or blank lines, exactly 5 fields per row, ids of one
    width that are known (when a scenario is given), and values that pass every check.
    """
    if not body or "#" in body or "\r" in body or '"' in body:
        return None
    raw = np.frombuffer(body.encode("utf-8"), dtype=np.uint8)
    ends = np.flatnonzero(raw == 10)
    if raw[-1] != 10:
        ends = np.append(ends, raw.size)
    starts = np.concatenate(([0], ends[:-1] + 1))
    n = starts.size
    if np.any(ends - starts < 9) or int(np.count_nonzero(raw == 44)) != 4 * n:  # 44: ','
        return None  # blank or short lines, or a row with the wrong field count
    width = int(np.flatnonzero(raw[: ends[0]] == 44)[0])
    if width == 0 or width > 64 or np.any(raw[starts + width] != 44):
        return None
    for j in range(width):
        if np.any(raw[starts + j] == 44):
            return None
    id_bytes = raw[starts[:, None] + np.arange(width)[None, :]]
    uniq, first, codes = np.unique(id_bytes.view(f"S{width}").ravel(), return_index=True, return_inverse=True)
    del id_bytes
    try:
        names = [u.decode("utf-8") for u in uniq]
    except UnicodeDecodeError:
        return None
    if any(nm != nm.strip() for nm in names):
        return None
    if scenario is not None and not set(names) <= {a.id for a in scenario.aps}:
        return None
    try:
        rec = np.loadtxt(
            io.StringIO(body), delimiter=",", usecols=(1, 2, 3, 4), dtype=_NUMERIC, comments=None, ndmin=1
        )
    except ValueError:
        return None
    if rec.size != n:
        return None
    x, y, k, v = rec["x"], rec["y"], rec["k"], rec["v"]
    lo_db, hi_db = SNR_PLAUSIBLE_DB
    if not (np.isfinite(x).all() and np.isfinite(y).all() and (k >= 0).all()):
        return None
    if not (np.isfinite(v).all() and (v >= lo_db).all() and (v <= hi_db).all()):
        return None
    if scenario is not None:
        m = scenario.map
        tol = _GRID_TOL_M
        inside = (
            (x >= m.x_min_m - tol) & (x <= m.x_max_m + tol) & (y >= m.y_min_m - tol) & (y <= m.y_max_m + tol)
        )
        if not inside.all():
            return None
    # AP names in order of first appearance, as the per-line pass sees them
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return rank[codes], [names[i] for i in order], x, y, k, v


def _parse_lines(p: Path, meta: dict[str, str], body: str, head: int, scenario: Scenario | None) -> RadioMap:
    """The per-line pass: every check names the line it fails on."""
    known = {a.id for a in scenario.aps} if scenario is not None else None
    lo_db, hi_db = SNR_PLAUSIBLE_DB
    ap_col: list[str] = []
    xs: list[float] = []
    ys: list[float] = []
    ks: list[int] = []
    vals: list[float] = []
    line_no: list[int] = []
    reader = csv.reader(body.splitlines())
    for offset, row in enumerate(reader):
        n = head + 2 + offset
        if not row or (len(row) == 1 and not row[0].strip()):
            continue
        if row[0].startswith("#"):
            continue
        if len(row) != len(COLUMNS):
            raise RfDataError(p, n, f"expected {len(COLUMNS)} fields ({','.join(COLUMNS)}), got {len(row)}")
        ap_id = row[0].strip()
        if not ap_id:
            raise RfDataError(p, n, "empty ap_id")
        if known is not None and ap_id not in known:
            raise RfDataError(p, n, f"unknown ap_id {ap_id!r}; scenario {scenario.name} has {sorted(known)}")
        try:
            x_m = float(row[1])
            y_m = float(row[2])
        except ValueError:
            raise RfDataError(p, n, f"x_m/y_m not numbers: {row[1]!r}, {row[2]!r}") from None
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise RfDataError(p, n, f"non-finite coordinates ({row[1]}, {row[2]})")
        try:
            k = int(row[3])
        except ValueError:
            raise RfDataError(p, n, f"sample is not an integer: {row[3]!r}") from None
        if k < 0:
            raise RfDataError(p, n, f"negative sample index {k}")
        try:
            v = float(row[4])
        except ValueError:
            raise RfDataError(p, n, f"snr_db is not a number: {row[4]!r}") from None
        if not math.isfinite(v) or not lo_db <= v <= hi_db:
            raise RfDataError(
                p, n, f"snr_db {row[4].strip()} outside the plausible range [{lo_db}, {hi_db}] dB"
            )
        if scenario is not None and not scenario.map.contains(x_m, y_m, -_GRID_TOL_M):
            raise RfDataError(p, n, f"point ({x_m}, {y_m}) is outside the map of scenario {scenario.name}")
        ap_col.append(ap_id)
        xs.append(x_m)
        ys.append(y_m)
        ks.append(k)
        vals.append(v)
        line_no.append(n)
    if not vals:
        raise RfDataError(p, head + 1, "no data rows")
    present = list(dict.fromkeys(ap_col))
    code = {a: i for i, a in enumerate(present)}
    codes = np.array([code[a] for a in ap_col], dtype=np.intp)
    return _assemble(
        p, meta, codes, present, np.array(xs), np.array(ys), np.array(ks), np.array(vals), line_no, scenario
    )


def _axis(p: Path, values: np.ndarray, name: str, spacing_m: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Unique axis values and each value's index; checks the axis is regular."""
    uniq = np.unique(values)
    if uniq.size > 1:
        steps = np.diff(uniq)
        step = steps[0] if spacing_m is None else spacing_m
        if np.any(np.abs(steps - step) > _GRID_TOL_M * max(1.0, step)):
            raise RfDataError(
                p, 0, f"{name} values {uniq.tolist()} do not form a regular grid with spacing {step:g} m"
            )
    return uniq, np.searchsorted(uniq, values)


def _assemble(
    p: Path,
    meta: dict[str, str],
    codes: np.ndarray,
    present: list[str],
    xs: np.ndarray,
    ys: np.ndarray,
    ks: np.ndarray,
    vals: np.ndarray,
    line_no: list[int] | None,
    scenario: Scenario | None,
) -> RadioMap:
    """The grid from parsed rows: codes index `present` (AP names in order of first appearance).

    `line_no` (per row) names lines in errors; None (the fast path) gives line 0, and load_csv
    then re-reads the file line by line to name the line.
    """
    # AP order: the scenario's when known (index = ApSpec order), else first appearance.
    if scenario is not None:
        ap_ids = tuple(a.id for a in scenario.aps)
        missing = [a for a in ap_ids if a not in present]
        if missing:
            raise RfDataError(p, 0, f"no rows for AP(s) {missing} of scenario {scenario.name}")
    else:
        ap_ids = tuple(present)
    index = {a: i for i, a in enumerate(ap_ids)}
    ai = np.array([index[a] for a in present], dtype=np.intp)[codes]
    spacing = scenario.rf.grid_spacing_m if scenario is not None else None
    ux, xi = _axis(p, xs, "x_m", spacing)
    uy, yi = _axis(p, ys, "y_m", spacing)
    n_s = int(ks.max()) + 1
    shape = (len(ap_ids), ux.size, uy.size, n_s)
    flat = np.ravel_multi_index((ai, xi, yi, ks), shape)
    order = np.argsort(flat, kind="stable")
    dup = np.nonzero(np.diff(flat[order]) == 0)[0]
    if dup.size:
        j = order[dup[0] + 1]
        raise RfDataError(
            p,
            line_no[j] if line_no is not None else 0,
            f"duplicate row for ({ap_ids[ai[j]]}, {xs[j]:g}, {ys[j]:g}, sample {ks[j]})",
        )
    total = int(np.prod(shape))
    if flat.size != total:
        seen = np.zeros(total, dtype=bool)
        seen[flat] = True
        a, ix, iy, k = (int(v) for v in np.unravel_index(int(np.argmin(seen)), shape))
        where = f"({ap_ids[a]}, {ux[ix]:g}, {uy[iy]:g})"
        size = (
            f"{shape[0]} APs x {shape[1]}x{shape[2]} points x {n_s} samples = {total} rows, got {flat.size}"
        )
        point_rows = np.flatnonzero((ai == a) & (xi == ix) & (yi == iy))
        if point_rows.size:
            # the point is there but short of samples: name its last row
            line, cause = int(point_rows[-1]), f"point {where} has no sample {k}"
        else:
            # the point is missing altogether: name the first row of that AP
            line, cause = int(np.flatnonzero(ai == a)[0]), f"no rows for point {where}"
        raise RfDataError(
            p, line_no[line] if line_no is not None else 0, f"incomplete grid: {cause} ({size})"
        )
    samples = np.empty(total)
    samples[flat] = vals
    return RadioMap(ux, uy, ap_ids, samples.reshape(shape), dict(meta))
