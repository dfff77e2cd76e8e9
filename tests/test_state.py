"""The Sec. 4.3.1 state builder: layout, pooling and every normalisation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge.state import (
    IDX_DIST,
    IDX_HEADING,
    IDX_PREV_AV,
    IDX_PREV_LV,
    IDX_SNR,
    SLICE_CAMERA,
    SLICE_LASER,
    assoc_slice,
    build_state,
    pool_camera,
    pool_laser,
    state_bounds,
    state_size,
)


def _state(**kw: object) -> np.ndarray:
    base: dict[str, object] = dict(
        laser_m=np.full(360, 3.5),
        camera_m=np.full(1920, 100.0),
        x_m=0.0,
        y_m=0.0,
        yaw_rad=0.0,
        target_x_m=2.0,
        target_y_m=0.0,
        prev_lv_mps=0.11,
        prev_av_radps=-1.42,
        snr_db=np.array([12.5, 25.0]),
        lv_max_mps=0.22,
        av_max_radps=2.84,
        map_diagonal_m=4.0,
    )
    base.update(kw)
    return build_state(**base)  # type: ignore[arg-type]


def test_size_for_two_aps() -> None:
    assert state_size(2) == 82 and _state().shape == (82,) and _state().dtype == np.float32


def test_serving_ap_one_hot_ends_the_learned_strategy_s_state() -> None:
    """with_assoc appends the serving AP one-hot after the M SNR entries; the first 80 + M values
    are the Sec. 4.3.1 state unchanged; an unknown (None) or out-of-range AP reads all 0."""
    plain = _state()
    for serving, hot in ((0, [1.0, 0.0]), (1, [0.0, 1.0]), (None, [0.0, 0.0]), (5, [0.0, 0.0])):
        s = _state(with_assoc=True, serving_ap=serving)
        assert s.shape == (state_size(2, with_assoc=True),) == (84,)
        np.testing.assert_array_equal(s[:82], plain)
        assert s[assoc_slice(2)].tolist() == hot
    lo, hi = state_bounds(2, with_assoc=True)
    assert lo[assoc_slice(2)].tolist() == [0.0, 0.0] and hi[assoc_slice(2)].tolist() == [1.0, 1.0]
    assert hi[IDX_SNR : IDX_SNR + 2].tolist() == [1.5, 1.5]


def test_laser_sectors() -> None:
    scan = np.full(360, 3.5)
    scan[0] = 1.0  # straight ahead: bearing 0 -> first left sector (index 8)
    scan[359] = 2.0  # bearing -1 deg: last right sector (index 7)
    scan[90] = 0.5  # left, bearing 90 -> sector (90 + 180) / 22.5 = 12
    scan[270] = 0.7  # right, bearing -90 -> sector 4
    scan[180] = 0.3  # straight behind, bearing -180 -> sector 0
    pooled = pool_laser(scan)
    assert pooled.shape == (16,)
    expect = np.full(16, 3.5)
    expect[[8, 7, 12, 4, 0]] = [1.0, 2.0, 0.5, 0.7, 0.3]
    np.testing.assert_allclose(pooled, expect)


def test_every_ray_belongs_to_exactly_one_sector() -> None:
    for k in range(360):
        scan = np.full(360, 3.5)
        scan[k] = 1.0
        assert (pool_laser(scan) == 1.0).sum() == 1


def test_camera_max_pool() -> None:
    row = np.zeros(1920)
    row[32 * 5 + 3] = 2.0
    pooled = pool_camera(row)
    assert pooled.shape == (60,) and pooled[5] == 2.0 and pooled.sum() == 2.0
    assert pool_camera(np.arange(100.0)).shape == (60,)  # W not a multiple of 60


def test_normalisation() -> None:
    laser = np.full(360, 3.5)
    laser[0] = 1.75
    cam = np.full(1920, 100.0)
    cam[:32] = 1.75
    s = _state(
        laser_m=laser, camera_m=cam, x_m=1.0, y_m=1.0, yaw_rad=math.pi / 2, target_x_m=1.0, target_y_m=0.0
    )
    assert s[SLICE_LASER][8] == pytest.approx(0.5) and s[SLICE_LASER].max() == 1.0
    assert s[SLICE_CAMERA][0] == pytest.approx(0.5) and s[SLICE_CAMERA][1:].min() == 1.0
    assert s[IDX_DIST] == pytest.approx(0.25)  # 1 m over a 4 m diagonal
    assert s[IDX_HEADING] == pytest.approx(-1.0)  # facing +y, target at -y: pi behind -> -1
    assert s[IDX_PREV_LV] == pytest.approx(0.5) and s[IDX_PREV_AV] == pytest.approx(-0.5)
    np.testing.assert_allclose(s[IDX_SNR:], [0.5, 1.0])  # the last M values: one per AP


def test_bounds_hold() -> None:
    lo, hi = state_bounds(2)
    rng = np.random.default_rng(0)
    for _ in range(50):
        s = _state(
            laser_m=rng.uniform(0, 3.5, 360),
            camera_m=rng.uniform(0, 100, 1920),
            yaw_rad=rng.uniform(-4, 4),
            prev_av_radps=rng.uniform(-3, 3),
            snr_db=rng.uniform(-20, 90, 2),
        )
        assert np.all(s >= lo) and np.all(s <= hi)
