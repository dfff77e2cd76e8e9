"""Radio propagation model: the SNR map of any floor, any AP set and any obstacle layout.

DARWIN's network side rests on SNR measured on a 0.5 m grid in a real lab (Sec. 5.1, Fig. 7,
Table 4). Those measurements are not public, so this model stands in for them: it generates the
shipped campaigns (`darwin rf campaign`) and it computes the map of a layout nobody measured (an
obstacle was moved, Sec. 5.5.1 replay then runs on measured + model difference, see `replay.py`).

Terms, each a textbook piece with a stated source (details and fitted values in docs/rf.md):

- Path loss: log-distance with a breakpoint. Free space (exponent 2, Friis) up to `breakpoint_m`,
  then exponent `exponent_far` (2.6, fitted to Table 4; ITU-R P.1238 gives 3.1 for offices with
  partitions at 5 GHz, line-of-sight rooms measure 1.6-3).
- Multipath: first-order image-method reflections from the walls, |Gamma|^2 = -wall_loss_db,
  summed in power with the direct path (incoherent: the 0.5 m grid is ~8 wavelengths at 5 GHz, so
  the small-scale phase pattern cannot be resolved and would only add noise to the map).
- Shelves: metallic, so opaque; energy reaches a shadowed receiver only by diffraction over the
  top edge or around the two vertical side edges (ITU-R P.526 single knife edge, J(v) Eq. 31, for
  each of the three routes, summed in power), in 3D: AP at ApSpec.height_m, receiver on the
  TurtleBot at `rx_height_m`, shelf of height Box.height_m. Several shelves add in dB (Epstein-
  Peterson style), capped at `max_obstacle_loss_db`. Wall reflections are not shadowed: they are
  the floor that keeps the dead zones behind shelves a few dB deep, as measured (Table 4's minima
  move by about 1 dB between S1 and S2-S4).
- Temporal fading: a stationary AR(1) process in dB per point and AP over the 120 samples of one
  minute (Sec. 5.1), with Table 4's tiny standard deviation (~0.05 dB: static receiver, static room);
  it is `twin.fading`'s (re-exported here).

Everything here is pure and vectorised over (AP, grid point); the per-shelf loss is a separate term
so that a layout change recomputes only the shelves that moved (`obstacle_loss_db`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from twin.fading import expected_sample_std_factor, fading_db  # noqa: F401 - re-exported
from twin.scenario import ApSpec, Box, MapSpec, Scenario, Wall

SPEED_OF_LIGHT_MPS = 299_792_458.0
THERMAL_NOISE_DBM_PER_HZ = -174.0  # kT at 290 K


@dataclass(frozen=True)
class PropagationParams:
    """Physical constants of the model. Defaults are the values fitted to the paper's lab (docs/rf.md)."""

    rx_height_m: float = 0.2  # receiver antenna on the TurtleBot3 (Sec. 5.1)
    breakpoint_m: float = 1.0  # free space up to here (ITU-R P.1238 reference distance)
    exponent_far: float = 2.6  # beyond the breakpoint: fitted to Table 4 (indoor LOS, 2-3 is usual)
    wall_loss_db: float = 3.0  # reflection loss of the lab walls at 5 GHz: fitted, |Gamma|^2 = 0.5
    noise_figure_db: float = 7.0  # USRP X310 + UBX-160 receive chain, typical
    through_loss_db: float = 30.0  # energy that leaks through a shelf (open wire racks leak more)
    max_obstacle_loss_db: float = 40.0  # total shelf loss cap (numerical floor of the model)
    min_edge_distance_m: float = 0.05  # knife-edge distances below this are clamped (near field)
    fading_std_db: float = 0.05  # Table 4 "std" column (per-point std over 120 samples)
    fading_rho: float = 0.5  # AR(1) correlation between consecutive 0.5 s samples

    def __post_init__(self) -> None:
        if not 0.0 <= self.fading_rho < 1.0:
            raise ValueError(f"fading_rho must be in [0, 1), got {self.fading_rho}")
        if self.breakpoint_m <= 0 or self.min_edge_distance_m <= 0:
            raise ValueError("breakpoint_m and min_edge_distance_m must be positive")


def grid_axes(map_spec: MapSpec, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid point coordinates along x and y: from the map's lower corner, `spacing_m` apart.

    The paper's floor (5 m x 3 m, 0.5 m) gives 11 x 7 = 77 points (Sec. 5.1); the warehouse
    (50 m x 30 m) gives 101 x 61. A span that is not a multiple of the spacing stops short of the
    upper wall rather than stepping outside the map.
    """
    nx = int(math.floor((map_spec.x_max_m - map_spec.x_min_m) / spacing_m + 1e-9)) + 1
    ny = int(math.floor((map_spec.y_max_m - map_spec.y_min_m) / spacing_m + 1e-9)) + 1
    xs_m = map_spec.x_min_m + spacing_m * np.arange(nx)
    ys_m = map_spec.y_min_m + spacing_m * np.arange(ny)
    return xs_m, ys_m


def noise_floor_dbm(bandwidth_mhz: float, noise_figure_db: float) -> float:
    """Thermal noise over the channel plus the receiver's noise figure."""
    return THERMAL_NOISE_DBM_PER_HZ + 10.0 * math.log10(bandwidth_mhz * 1e6) + noise_figure_db


def path_loss_db(distance_m: np.ndarray, freq_ghz: float, params: PropagationParams) -> np.ndarray:
    """Log-distance path loss with a breakpoint: Friis up to the breakpoint, then `exponent_far`."""
    d_m = np.maximum(distance_m, 0.1)  # nothing sits closer than 10 cm to an antenna
    wavelength_m = SPEED_OF_LIGHT_MPS / (freq_ghz * 1e9)
    fspl_1m_db = 20.0 * math.log10(4.0 * math.pi / wavelength_m)
    d_bp = params.breakpoint_m
    near_db = fspl_1m_db + 20.0 * np.log10(d_m)
    far_db = fspl_1m_db + 20.0 * math.log10(d_bp) + 10.0 * params.exponent_far * np.log10(d_m / d_bp)
    return np.where(d_m <= d_bp, near_db, far_db)


def knife_edge_loss_db(v: np.ndarray) -> np.ndarray:
    """ITU-R P.526-15 Eq. 31: single knife-edge diffraction loss J(v), 0 for v <= -0.78."""
    w = v - 0.1
    loss_db = 6.9 + 20.0 * np.log10(np.sqrt(w * w + 1.0) + w)
    return np.where(v > -0.78, loss_db, 0.0)


@dataclass(frozen=True)
class _Pairs:
    """Every (AP, grid point) pair flattened to 1D arrays, with the direct path's geometry."""

    ax_m: np.ndarray
    ay_m: np.ndarray
    az_m: np.ndarray
    rx_m: np.ndarray
    ry_m: np.ndarray
    rz_m: float
    wavelength_m: np.ndarray
    dx_m: np.ndarray  # receiver - AP in the floor plane
    dy_m: np.ndarray
    len2_m: np.ndarray  # floor-plane length of the path
    len3_m: np.ndarray  # 3D length of the path

    def take(self, idx: np.ndarray) -> _Pairs:
        return _Pairs(
            **{k: (v if np.isscalar(v) else v[idx]) for k, v in self.__dict__.items()}  # type: ignore[arg-type]
        )


def _pairs(aps: Sequence[ApSpec], xs_m: np.ndarray, ys_m: np.ndarray, params: PropagationParams) -> _Pairs:
    gx, gy = np.meshgrid(xs_m, ys_m, indexing="ij")
    n_pts = gx.size
    per_ap = lambda values: np.repeat(np.asarray(values, dtype=float), n_pts)  # noqa: E731
    ax = per_ap([a.x_m for a in aps])
    ay = per_ap([a.y_m for a in aps])
    az = per_ap([a.height_m for a in aps])
    rx = np.tile(gx.ravel(), len(aps))
    ry = np.tile(gy.ravel(), len(aps))
    dx, dy = rx - ax, ry - ay
    len2 = np.maximum(np.hypot(dx, dy), 1e-9)
    return _Pairs(
        ax_m=ax,
        ay_m=ay,
        az_m=az,
        rx_m=rx,
        ry_m=ry,
        rz_m=params.rx_height_m,
        wavelength_m=per_ap([SPEED_OF_LIGHT_MPS / (a.freq_ghz * 1e9) for a in aps]),
        dx_m=dx,
        dy_m=dy,
        len2_m=len2,
        len3_m=np.hypot(len2, params.rx_height_m - az),
    )


@dataclass(frozen=True)
class _Geometry:
    """AP positions and receiver grid as (n_ap, 1) and (1, n_pts) for broadcasting."""

    ax_m: np.ndarray
    ay_m: np.ndarray
    az_m: np.ndarray
    rx_m: np.ndarray
    ry_m: np.ndarray
    rz_m: float


def _geometry(
    aps: Sequence[ApSpec], xs_m: np.ndarray, ys_m: np.ndarray, params: PropagationParams
) -> _Geometry:
    gx, gy = np.meshgrid(xs_m, ys_m, indexing="ij")
    col = lambda values: np.asarray(values, dtype=float)[:, None]  # noqa: E731
    return _Geometry(
        ax_m=col([a.x_m for a in aps]),
        ay_m=col([a.y_m for a in aps]),
        az_m=col([a.height_m for a in aps]),
        rx_m=gx.reshape(1, -1),
        ry_m=gy.reshape(1, -1),
        rz_m=params.rx_height_m,
    )


def _line_box_interval(
    px: np.ndarray, py: np.ndarray, nx: np.ndarray, ny: np.ndarray, box: Box
) -> tuple[np.ndarray, np.ndarray]:
    """Interval of s for which (px, py) + s * (nx, ny) lies in the box footprint (lo > hi: empty)."""
    big = 1e9
    with np.errstate(divide="ignore", invalid="ignore"):
        sx1 = (box.x_min_m - px) / nx
        sx2 = (box.x_max_m - px) / nx
        sy1 = (box.y_min_m - py) / ny
        sy2 = (box.y_max_m - py) / ny
    flat_x = np.abs(nx) < 1e-12
    flat_y = np.abs(ny) < 1e-12
    in_x = (px >= box.x_min_m) & (px <= box.x_max_m)
    in_y = (py >= box.y_min_m) & (py <= box.y_max_m)
    lo_x = np.where(flat_x, np.where(in_x, -big, big), np.minimum(sx1, sx2))
    hi_x = np.where(flat_x, np.where(in_x, big, -big), np.maximum(sx1, sx2))
    lo_y = np.where(flat_y, np.where(in_y, -big, big), np.minimum(sy1, sy2))
    hi_y = np.where(flat_y, np.where(in_y, big, -big), np.maximum(sy1, sy2))
    return np.maximum(lo_x, lo_y), np.minimum(hi_x, hi_y)


def _corners(box: Box) -> tuple[tuple[float, float], ...]:
    return (
        (box.x_min_m, box.y_min_m),
        (box.x_max_m, box.y_min_m),
        (box.x_min_m, box.y_max_m),
        (box.x_max_m, box.y_max_m),
    )


def _box_loss_db(pairs: _Pairs, box: Box, params: PropagationParams) -> np.ndarray:
    """Diffraction loss of one shelf on the direct AP -> receiver path, one value per pair.

    In the plane of the path, the shelf is the part of its footprint between AP and receiver
    (clipped to the path's extent) and from the floor to Box.height_m. The ray must go over the
    top edge (clearance h = top - ray height where the ray is lowest over the shelf) or around
    either side edge (clearance = how far the shelf reaches across the ray). Each route is a knife
    edge with Fresnel parameter v = h sqrt(2 (d1 + d2) / (lambda d1 d2)) (ITU-R P.526 Eq. 26);
    the three diffracted powers add, and the shelf passes `through_loss_db` of the power through
    its open structure. A route with v <= -0.78 is unobstructed (J = 0), so the loss is exactly 0
    when the ray clears the shelf sideways by more than 0.78 sqrt(lambda (d1 + d2) / 8) >= 0.78
    times the Fresnel radius: those pairs (about 95% in the warehouse) are skipped, exactly.
    """
    out = np.zeros(pairs.ax_m.size)
    d_min = params.min_edge_distance_m
    inv_len2 = 1.0 / pairs.len2_m
    ux, uy = pairs.dx_m * inv_len2, pairs.dy_m * inv_len2
    margin = 0.78 * np.sqrt(pairs.wavelength_m * (pairs.len3_m + 2.0 * d_min) / 8.0) * 1.001
    s_hi = np.full(out.size, -np.inf)
    s_lo = np.full(out.size, np.inf)
    t_hi = np.full(out.size, -np.inf)
    t_lo = np.full(out.size, np.inf)
    for cx, cy in _corners(box):
        ex, ey = cx - pairs.ax_m, cy - pairs.ay_m
        s = ey * ux - ex * uy  # signed distance left of the path
        t = (ex * ux + ey * uy) * inv_len2  # fraction along the path
        np.maximum(s_hi, s, out=s_hi)
        np.minimum(s_lo, s, out=s_lo)
        np.maximum(t_hi, t, out=t_hi)
        np.minimum(t_lo, t, out=t_lo)
    # A receiver inside the footprint cannot be reached by a robot (replay never selects such a
    # grid point: the robot's radius keeps it at least half a spacing away), so the box does not
    # shadow it; this keeps a complete grid smooth (docs/rf.md).
    own = (
        (pairs.rx_m >= box.x_min_m)
        & (pairs.rx_m <= box.x_max_m)
        & (pairs.ry_m >= box.y_min_m)
        & (pairs.ry_m <= box.y_max_m)
    )
    maybe = (s_hi > -margin) & (s_lo < margin) & (t_hi > 0.0) & (t_lo < 1.0) & ~own
    idx = np.flatnonzero(maybe)
    if idx.size:
        out[idx] = _box_loss_detail_db(pairs.take(idx), box, params)
    return out


def _box_loss_detail_db(g: _Pairs, box: Box, params: PropagationParams) -> np.ndarray:
    len2_m = g.len2_m
    ux, uy = g.dx_m / len2_m, g.dy_m / len2_m
    nx, ny = -uy, ux  # left normal of the path in the floor plane
    t_c = np.stack([((cx - g.ax_m) * ux + (cy - g.ay_m) * uy) / len2_m for cx, cy in _corners(box)])
    s_c = np.stack([(cx - g.ax_m) * nx + (cy - g.ay_m) * ny for cx, cy in _corners(box)])
    inside = (t_c >= 0.0) & (t_c <= 1.0)
    s_max = np.max(np.where(inside, s_c, -np.inf), axis=0)
    s_min = np.min(np.where(inside, s_c, np.inf), axis=0)
    # Where the footprint crosses the lines through the AP (t = 0) and the receiver (t = 1),
    # perpendicular to the path, the clipped footprint has extra vertices.
    for t_end in (0.0, 1.0):
        lo, hi = _line_box_interval(g.ax_m + t_end * g.dx_m, g.ay_m + t_end * g.dy_m, nx, ny, box)
        hit = lo <= hi
        s_max = np.where(hit, np.maximum(s_max, hi), s_max)
        s_min = np.where(hit, np.minimum(s_min, lo), s_min)
    t_lo = np.clip(np.min(t_c, axis=0), 0.0, 1.0)
    t_hi = np.clip(np.max(t_c, axis=0), 0.0, 1.0)
    present = (s_max >= s_min) & (t_hi > t_lo)

    len3_m = g.len3_m
    z_lo = g.az_m + (g.rz_m - g.az_m) * t_lo
    z_hi = g.az_m + (g.rz_m - g.az_m) * t_hi
    t_top = np.where(z_hi <= z_lo, t_hi, t_lo)  # the ray is lowest (nearest the top edge) here
    h_top = np.where(present, box.height_m - np.minimum(z_lo, z_hi), -1.0)
    t_side = 0.5 * (t_lo + t_hi)
    h_left = np.where(present, s_max, -1.0)
    h_right = np.where(present, -s_min, -1.0)
    d_min = params.min_edge_distance_m

    def route_gain(h_m: np.ndarray, t: np.ndarray) -> np.ndarray:
        d1 = np.maximum(t * len3_m, d_min)
        d2 = np.maximum((1.0 - t) * len3_m, d_min)
        v = h_m * np.sqrt(2.0 * (d1 + d2) / (g.wavelength_m * d1 * d2))
        return 10.0 ** (-knife_edge_loss_db(v) / 10.0)

    gain = route_gain(h_top, t_top) + route_gain(h_left, t_side) + route_gain(h_right, t_side)
    gain = gain + np.where(present, 10.0 ** (-params.through_loss_db / 10.0), 0.0)
    return -10.0 * np.log10(np.minimum(gain, 1.0))


def obstacle_loss_db(
    aps: Sequence[ApSpec],
    xs_m: np.ndarray,
    ys_m: np.ndarray,
    boxes: Sequence[Box],
    params: PropagationParams,
) -> np.ndarray:
    """Per-shelf diffraction loss on the direct path, shape (n_box, n_ap, nx, ny), in dB.

    Kept per shelf so that moving one shelf recomputes one slice (see replay.RadioTwin).
    """
    pairs = _pairs(aps, xs_m, ys_m, params)
    out = np.zeros((len(boxes), len(aps), xs_m.size, ys_m.size))
    for k, box in enumerate(boxes):
        out[k] = _box_loss_db(pairs, box, params).reshape(len(aps), xs_m.size, ys_m.size)
    return out


def _mirror(px: np.ndarray, py: np.ndarray, wall: Wall) -> tuple[np.ndarray, np.ndarray]:
    wx, wy = wall.x2_m - wall.x1_m, wall.y2_m - wall.y1_m
    w2 = wx * wx + wy * wy
    t = ((px - wall.x1_m) * wx + (py - wall.y1_m) * wy) / w2
    fx, fy = wall.x1_m + t * wx, wall.y1_m + t * wy
    return 2.0 * fx - px, 2.0 * fy - py


def _reflection_point_on_wall(
    ix: np.ndarray, iy: np.ndarray, rx: np.ndarray, ry: np.ndarray, wall: Wall
) -> np.ndarray:
    """True where the image -> receiver segment crosses the wall segment (a valid specular path)."""
    wx, wy = wall.x2_m - wall.x1_m, wall.y2_m - wall.y1_m
    ex, ey = rx - ix, ry - iy
    denom = ex * wy - ey * wx
    qx, qy = wall.x1_m - ix, wall.y1_m - iy
    with np.errstate(divide="ignore", invalid="ignore"):
        t_path = (qx * wy - qy * wx) / denom
        t_wall = (qx * ey - qy * ex) / denom
    ok = (np.abs(denom) > 1e-12) & (t_path >= 0.0) & (t_path <= 1.0) & (t_wall >= 0.0) & (t_wall <= 1.0)
    return ok


@dataclass(frozen=True)
class FreeTerms:
    """The obstacle-independent part of a map: direct and wall-reflected received power, noise."""

    direct_dbm: np.ndarray  # (n_ap, nx, ny) direct path, before shelf loss
    reflected_mw: np.ndarray  # (n_ap, nx, ny) sum of first-order wall reflections, linear
    noise_dbm: np.ndarray  # (n_ap,)


def free_terms(
    aps: Sequence[ApSpec], map_spec: MapSpec, xs_m: np.ndarray, ys_m: np.ndarray, params: PropagationParams
) -> FreeTerms:
    """Direct path and first-order wall reflections (image method) for every AP and grid point."""
    geo = _geometry(aps, xs_m, ys_m, params)
    shape = (len(aps), xs_m.size, ys_m.size)
    dz = geo.rz_m - geo.az_m
    direct_m = np.sqrt((geo.rx_m - geo.ax_m) ** 2 + (geo.ry_m - geo.ay_m) ** 2 + dz**2)
    tx_dbm = np.asarray([a.tx_power_dbm for a in aps], dtype=float)[:, None]
    freqs = [a.freq_ghz for a in aps]
    direct_dbm = np.stack([tx_dbm[i] - path_loss_db(direct_m[i], f, params) for i, f in enumerate(freqs)])
    reflected_mw = np.zeros((len(aps), xs_m.size * ys_m.size))
    for wall in map_spec.all_walls():
        ix, iy = _mirror(geo.ax_m, geo.ay_m, wall)
        valid = _reflection_point_on_wall(ix, iy, geo.rx_m, geo.ry_m, wall)
        # the AP and the receiver must face the same side of the wall
        side_ap = (wall.x2_m - wall.x1_m) * (geo.ay_m - wall.y1_m) - (wall.y2_m - wall.y1_m) * (
            geo.ax_m - wall.x1_m
        )
        side_rx = (wall.x2_m - wall.x1_m) * (geo.ry_m - wall.y1_m) - (wall.y2_m - wall.y1_m) * (
            geo.rx_m - wall.x1_m
        )
        valid &= (side_ap * side_rx >= 0) & (side_ap != 0)
        image_m = np.sqrt((geo.rx_m - ix) ** 2 + (geo.ry_m - iy) ** 2 + dz**2)
        for i, f in enumerate(freqs):
            p_dbm = tx_dbm[i] - path_loss_db(image_m[i], f, params) - params.wall_loss_db
            reflected_mw[i] += np.where(valid[i], 10.0 ** (p_dbm / 10.0), 0.0)
    noise = np.asarray([noise_floor_dbm(a.bandwidth_mhz, params.noise_figure_db) for a in aps])
    return FreeTerms(direct_dbm.reshape(shape), reflected_mw.reshape(shape), noise)


def combine_snr_db(free: FreeTerms, box_loss_db: np.ndarray, params: PropagationParams) -> np.ndarray:
    """Mean SNR map (n_ap, nx, ny): shadowed direct path plus wall reflections, over the noise floor."""
    total_loss_db = (
        np.minimum(box_loss_db.sum(axis=0), params.max_obstacle_loss_db) if len(box_loss_db) else 0.0
    )
    power_mw = 10.0 ** ((free.direct_dbm - total_loss_db) / 10.0) + free.reflected_mw
    return 10.0 * np.log10(power_mw) - free.noise_dbm[:, None, None]


def mean_snr_map_db(
    scenario: Scenario, obstacles: Sequence[Box] | None = None, params: PropagationParams | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xs_m, ys_m, mean SNR (n_ap, nx, ny)) of a scenario with the given (default: its own) shelves."""
    params = params or PropagationParams()
    boxes = scenario.obstacles if obstacles is None else tuple(obstacles)
    xs_m, ys_m = grid_axes(scenario.map, scenario.rf.grid_spacing_m)
    free = free_terms(scenario.aps, scenario.map, xs_m, ys_m, params)
    loss = obstacle_loss_db(scenario.aps, xs_m, ys_m, boxes, params)
    return xs_m, ys_m, combine_snr_db(free, loss, params)


# ---------------------------------------------------------------------------------------------
# Synthetic measurement campaigns (Sec. 5.1 stand-in). A measured map is the large-scale model
# above plus what the model cannot know: a frozen, location-specific residual (log-normal
# shadowing, Rappaport Eq. 4.69: clutter, cables, people, the small-scale multipath pattern seen by
# a static receiver) and the temporal fading over the minute of sampling.


@dataclass(frozen=True)
class CampaignCalibration:
    """Per-scenario constants fitted to one row of Table 4 (docs/rf.md lists the values).

    The nominal transmit power is ApSpec.tx_power_dbm in the scenario file; `gain_db` is the
    campaign's own per-AP offset on top of it (cable, antenna pattern and USRP gain setting of the
    measured lab, which the model cannot know), fitted so that the campaign mean meets Table 4.
    It cancels in replay's model difference (replay.RadioTwin), so it only shifts the campaign.
    """

    seed: int | None = None  # campaign seed (None: the scenario's seed)
    through_loss_db: float = 30.0  # shelf transmission loss (open metal racks leak)
    shadow_sigma_db: tuple[float, ...] = ()  # per AP, std of the frozen log-normal residual
    scatter_ratio: tuple[float, ...] = ()  # per AP, mean scattered / modelled power (1/K, Rician)
    fading_std_db: tuple[float, ...] = ()  # per AP, Table 4 "std" column
    gain_db: tuple[float, ...] = ()  # per AP, campaign gain on top of ApSpec.tx_power_dbm


def synthesize_campaign(
    scenario: Scenario,
    calibration: CampaignCalibration,
    n_samples: int,
    rng: np.random.Generator,
    params: PropagationParams | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xs_m, ys_m, samples_db (n_ap, nx, ny, n_samples)) of a synthetic campaign.

    Per point and AP: received power = shelf-shadowed direct path + wall reflections (the model)
    + a scattered part, then a log-normal residual, then temporal fading over the samples.
    The scattered part is power from scatterers the model does not know (racks, equipment, the
    shelves' own structure): Rayleigh in amplitude, so exponential in power, with mean
    `scatter_ratio` times the *unshadowed* power, because diffuse energy arrives from every
    direction and one shelf does not block it. It fills the shelves' shadows partly (Table 4's
    minima barely move between S1 and S2-S4) and makes the maxima stand further above the mean
    than the minima sit below it. Draw order (part of reproducibility): log-normal field,
    scattered field, fading.
    """
    base = params or PropagationParams()
    params = PropagationParams(**{**base.__dict__, "through_loss_db": calibration.through_loss_db})
    xs_m, ys_m = grid_axes(scenario.map, scenario.rf.grid_spacing_m)
    free = free_terms(scenario.aps, scenario.map, xs_m, ys_m, params)
    loss_db = obstacle_loss_db(scenario.aps, xs_m, ys_m, scenario.obstacles, params)
    n_ap = len(scenario.aps)
    shape = free.direct_dbm.shape
    sigma = _per_ap(calibration.shadow_sigma_db, n_ap, 0.0)[:, None, None]
    scatter = _per_ap(calibration.scatter_ratio, n_ap, 0.0)[:, None, None]
    fade = _per_ap(calibration.fading_std_db, n_ap, params.fading_std_db)
    gauss = rng.standard_normal(shape)
    expo = rng.exponential(1.0, shape)
    gain = _per_ap(calibration.gain_db, n_ap, 0.0)[:, None, None]
    mean_db = campaign_mean_db(free, loss_db, params, sigma, scatter, gauss, expo) + gain
    # Scale the AR(1) so that the expected per-point sample std equals the Table 4 value.
    std = fade / expected_sample_std_factor(n_samples, params.fading_rho)
    samples = mean_db[..., None] + fading_db(shape, n_samples, std[:, None, None], params.fading_rho, rng)
    return xs_m, ys_m, samples


def campaign_mean_db(
    free: FreeTerms,
    loss_db: np.ndarray,
    params: PropagationParams,
    sigma_db: np.ndarray,
    scatter_ratio: np.ndarray,
    gauss: np.ndarray,
    expo: np.ndarray,
) -> np.ndarray:
    """Per-point mean SNR of a synthetic campaign from the model terms and the frozen random fields."""
    model_db = combine_snr_db(free, loss_db, params)
    free_db = combine_snr_db(free, loss_db[:0], params)
    power = 10.0 ** (model_db / 10.0) + scatter_ratio * expo * 10.0 ** (free_db / 10.0)
    return 10.0 * np.log10(power) + sigma_db * gauss


def _per_ap(values: tuple[float, ...], n_ap: int, default: float) -> np.ndarray:
    if not values:
        return np.full(n_ap, default)
    if len(values) != n_ap:
        raise ValueError(f"calibration has {len(values)} per-AP values for {n_ap} APs")
    return np.asarray(values, dtype=float)


# Fitted to Table 4 (Sec. 5.1) by `darwin rf fit SCENARIO --seeds 400` against the transmit powers
# in the scenario files; `gain_db` is the campaign's offset on top of them. `seed` is the campaign
# seed whose frozen residual fields meet Table 4's extremes (the extremes of 77 points are single
# draws; docs/rf.md). Among fits within half the tolerance (normalised error <= 0.5, 1.0 = at the
# tolerance edge) the fit keeps the deepest dead zones (Fig. 7): mean drop over the shelves' shadow
# cells per AP S2 (3.35, 3.76), S3 (2.36, -), S4 (-, 3.76) dB; errors S1 0.46, S2 0.47, S3 0.48,
# S4 0.49. tests/test_rfdata.py rechecks the shipped files against Table 4.
PAPER_CAMPAIGNS: Mapping[str, CampaignCalibration] = MappingProxyType(
    {
        "S1": CampaignCalibration(2, 30.0, (0.0, 0.0), (0.9, 0.8), (0.05, 0.06), (-4.92, -5.34)),
        "S2": CampaignCalibration(258, 30.0, (0.0, 2.1), (2.0, 0.0), (0.06, 0.04), (-5.07, -1.0)),
        "S3": CampaignCalibration(14, 15.0, (2.5, 0.0), (0.4, 0.5), (0.05, 0.041), (-1.78, -2.67)),
        "S4": CampaignCalibration(276, 30.0, (0.5, 1.5), (0.8, 0.0), (0.06, 0.04), (-3.1, -1.43)),
    }
)
