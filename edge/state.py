"""Module 3 state (Sec. 4.3.1): a pure builder from raw laser, camera, pose, target, previous action
and per-AP SNR arrays. The live edge and the training environment both call `build_state`.

Layout (float32, length 16 + 60 + 2 + 2 + M; 82 for M = 2 — see docs/module3.md on the paper's 81):

  [0:8]    laser, right half, 8 sectors of 22.5 deg from straight behind (-180 deg) to straight ahead
  [8:16]   laser, left half, 8 sectors from straight ahead to straight behind (+180 deg)
           each sector is the MIN of its rays (min-pooled: the nearest return is what matters),
           range / 3.5 m, clipped to [0, 1]
  [16:76]  camera depth row, max-pooled from W columns to 60 bins (left to right, as the paper does),
           depth / 3.5 m clipped to [0, 1] (anything beyond the laser's range reads 1, as does 100 m
           "no hit")
  [76]     distance to the target / the map diagonal, clipped to [0, 1]
  [77]     heading error to the target (target bearing - yaw, wrapped to [-pi, pi)) / pi, in [-1, 1]
  [78]     previous executed lv / lv_max, in [0, 1]
  [79]     previous executed av / av_max, in [-1, 1]
  [80:80+M] SNR of each AP, snr_db / 25 clipped to [0, 1.5] (`edge.reward.snr_unit`)
  [80+M:80+2M] only with `with_assoc` (the learned strategy's state): the serving AP, one-hot (all 0
           while the edge does not know it). Not in Sec. 4.3.1: the learned strategy's handover rule
           (edge.policy.HandoverRule) moves from the serving AP with a hysteresis, so the result of
           the actor's AP outputs depends on an AP the paper's state does not show
           (docs/notes/2026-12-25-assoc-state.md).

Laser convention (twin.sensors): ray k points at yaw + k deg counter-clockwise, so ray 0 is straight
ahead, rays 1..179 are on the left and rays 181..359 on the right.
"""

from __future__ import annotations

import math

import numpy as np

from edge.reward import SNR_SCALE_DB, SNR_UNIT_MAX

LASER_RAYS = 360
LASER_BINS = 16  # Sec. 4.3.1: 8 right-half + 8 left-half values
CAMERA_BINS = 60  # Sec. 4.3.1: camera row max-pooled to 60
LASER_NORM_M = 3.5  # LDS-01 maximum range
CAMERA_NORM_M = 3.5  # the same scale as the laser, so near obstacles are resolved

# Sector k (0..15) covers bearings [-180 + 22.5 k, -180 + 22.5 (k + 1)) deg. With rays at whole
# degrees, the start rays of the sectors in "bearing + 180" order are ceil(22.5 k).
_SECTOR_STARTS = np.array([math.ceil(22.5 * k) for k in range(LASER_BINS)], dtype=np.intp)
# index j of the rolled scan is bearing j - 180 deg, i.e. ray (j + 180) mod 360
_ROLL = (np.arange(LASER_RAYS) + 180) % LASER_RAYS
# the same sectors' start rays in ray order (sector 8 starts at ray 0), and the sector order back
_RAY_STARTS = np.sort(_ROLL[_SECTOR_STARTS])
_SECTOR_ORDER = np.argsort(np.argsort(_ROLL[_SECTOR_STARTS]))

SLICE_LASER = slice(0, LASER_BINS)
SLICE_CAMERA = slice(LASER_BINS, LASER_BINS + CAMERA_BINS)
IDX_DIST = LASER_BINS + CAMERA_BINS
IDX_HEADING = IDX_DIST + 1
IDX_PREV_LV = IDX_DIST + 2
IDX_PREV_AV = IDX_DIST + 3
IDX_SNR = IDX_DIST + 4


def state_size(n_aps: int, with_assoc: bool = False) -> int:
    return LASER_BINS + CAMERA_BINS + 4 + n_aps * (2 if with_assoc else 1)


def snr_slice(n_aps: int) -> slice:
    return slice(IDX_SNR, IDX_SNR + n_aps)


def assoc_slice(n_aps: int) -> slice:
    """Where the serving AP's one-hot sits in a `with_assoc` state."""
    return slice(IDX_SNR + n_aps, IDX_SNR + 2 * n_aps)


def state_bounds(n_aps: int, with_assoc: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of every state entry (for the Gymnasium observation space)."""
    lo = np.zeros(state_size(n_aps, with_assoc), dtype=np.float32)
    hi = np.ones(state_size(n_aps, with_assoc), dtype=np.float32)
    lo[IDX_HEADING] = -1.0
    lo[IDX_PREV_AV] = -1.0
    hi[snr_slice(n_aps)] = SNR_UNIT_MAX
    return lo, hi


def pool_laser(laser_m: np.ndarray) -> np.ndarray:
    """360 ranges -> 16 sector minima in metres (right half first, see the module docstring)."""
    scan = np.asarray(laser_m, dtype=np.float64)
    if scan.shape != (LASER_RAYS,):
        raise ValueError(f"laser must have {LASER_RAYS} rays, got shape {scan.shape}")
    # the sectors' minima over the unrolled scan (sectors 8..15 start at rays 0..158, 0..7 at rays
    # 180..338), put back in sector order: the same minima as reducing scan[_ROLL] at _SECTOR_STARTS
    return np.minimum.reduceat(scan, _RAY_STARTS)[_SECTOR_ORDER]


# (W, bins) -> the bin start columns (np.maximum.reduceat), computed once per camera width
_CAMERA_STARTS: dict[tuple[int, int], np.ndarray] = {}


def camera_bin_starts(width: int, bins: int = CAMERA_BINS) -> np.ndarray:
    """The first column of each of `bins` camera bins over `width` columns (pool_camera's)."""
    return _camera_starts(width, bins)


def _camera_starts(width: int, bins: int) -> np.ndarray:
    starts = _CAMERA_STARTS.get((width, bins))
    if starts is None:
        starts = (np.arange(bins) * width) // bins
        _CAMERA_STARTS[(width, bins)] = starts
    return starts


def pool_camera(depth_m: np.ndarray, bins: int = CAMERA_BINS) -> np.ndarray:
    """W depth columns -> `bins` maxima (W need not be a multiple of `bins`)."""
    row = np.asarray(depth_m, dtype=np.float64)
    if row.ndim != 1 or row.size < bins:
        raise ValueError(f"camera row must be 1-D with at least {bins} columns, got shape {row.shape}")
    return np.maximum.reduceat(row, _camera_starts(row.size, bins))


# (n_aps, with_assoc) -> (norm, lo, hi) over the state's entries: 3.5 m, [0, 1] for laser and
# camera, 25 dB and [0, 1.5] for the SNR (edge.reward.snr_unit), 1 and no bounds for the 4 entries
# set one by one and the serving AP's one-hot
_SCALES: dict[tuple[int, bool], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _scales(n_aps: int, with_assoc: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    sc = _SCALES.get((n_aps, with_assoc))
    if sc is None:
        n = state_size(n_aps, with_assoc)
        norm, lo, hi = np.ones(n), np.full(n, -np.inf), np.full(n, np.inf)
        norm[SLICE_LASER], lo[SLICE_LASER], hi[SLICE_LASER] = LASER_NORM_M, 0.0, 1.0
        norm[SLICE_CAMERA], lo[SLICE_CAMERA], hi[SLICE_CAMERA] = CAMERA_NORM_M, 0.0, 1.0
        snr = snr_slice(n_aps)
        norm[snr], lo[snr], hi[snr] = SNR_SCALE_DB, 0.0, SNR_UNIT_MAX
        sc = _SCALES[(n_aps, with_assoc)] = (norm, lo, hi)
    return sc


def wrap_angle(a_rad: float) -> float:
    return (a_rad + math.pi) % (2.0 * math.pi) - math.pi


def target_error(x_m: float, y_m: float, yaw_rad: float, tx_m: float, ty_m: float) -> tuple[float, float]:
    """Distance (m) and heading error (rad, wrapped) from a pose to a target point."""
    dx, dy = tx_m - x_m, ty_m - y_m
    return math.hypot(dx, dy), wrap_angle(math.atan2(dy, dx) - yaw_rad)


def build_state(
    *,
    laser_m: np.ndarray,
    camera_m: np.ndarray,
    x_m: float,
    y_m: float,
    yaw_rad: float,
    target_x_m: float,
    target_y_m: float,
    prev_lv_mps: float,
    prev_av_radps: float,
    snr_db: np.ndarray,
    lv_max_mps: float,
    av_max_radps: float,
    map_diagonal_m: float,
    with_assoc: bool = False,
    serving_ap: int | None = None,
) -> np.ndarray:
    """The Sec. 4.3.1 state vector (see the module docstring for the layout and normalisation);
    `with_assoc` appends the serving AP `serving_ap` one-hot (None, or an index out of range: all 0,
    the edge does not know the association)."""
    snr = np.asarray(snr_db, dtype=np.float64)
    if snr.ndim != 1:
        snr = snr.ravel()
    scan = np.asarray(laser_m, dtype=np.float64)
    if scan.shape != (LASER_RAYS,):
        raise ValueError(f"laser must have {LASER_RAYS} rays, got shape {scan.shape}")
    row = np.asarray(camera_m, dtype=np.float64)
    if row.ndim != 1 or row.size < CAMERA_BINS:
        raise ValueError(f"camera row must be 1-D with at least {CAMERA_BINS} columns, got shape {row.shape}")
    norm, lo, hi = _scales(snr.size, with_assoc)
    # One float64 vector with pool_laser, pool_camera, the 4 scalars and the SNR, divided by its
    # norms and clipped elementwise, cast to float32 once: the same values as np.clip(pool / 3.5,
    # 0, 1) and snr_unit(snr). The 4 scalars have norm 1 and bounds -inf / inf, which leave every
    # float (NaN included) unchanged, and astype rounds them to float32 as item assignment would.
    v = np.empty(norm.size)
    np.minimum.reduceat(scan, _RAY_STARTS).take(_SECTOR_ORDER, out=v[SLICE_LASER])
    if row.size == CAMERA_BINS:
        v[SLICE_CAMERA] = row  # one column per bin: the max-pooling is the identity
    else:
        np.maximum.reduceat(row, _camera_starts(row.size, CAMERA_BINS), out=v[SLICE_CAMERA])
    dist_m, heading_rad = target_error(x_m, y_m, yaw_rad, target_x_m, target_y_m)
    v[IDX_DIST] = min(dist_m / map_diagonal_m, 1.0)
    v[IDX_HEADING] = heading_rad / math.pi
    v[IDX_PREV_LV] = min(max(prev_lv_mps / lv_max_mps, 0.0), 1.0)
    v[IDX_PREV_AV] = min(max(prev_av_radps / av_max_radps, -1.0), 1.0)
    v[snr_slice(snr.size)] = snr
    if with_assoc:
        hot = v[assoc_slice(snr.size)]
        hot[:] = 0.0  # v is np.empty
        if serving_ap is not None and 0 <= serving_ap < snr.size:
            hot[serving_ap] = 1.0
    v /= norm
    np.maximum(v, lo, out=v)
    np.minimum(v, hi, out=v)
    return v.astype(np.float32)
