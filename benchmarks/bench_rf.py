"""RF twin figures: map computation, SNR lookups and link states, with same-run baselines.

- Map: the paper floor (77 points x 2 APs) and the 50 m x 30 m warehouse (6,161 points x 8 APs,
  40 shelves). Baseline: the same model without the exact skip of pairs whose ray clears a shelf
  by more than the knife-edge cut (every pair goes through the diffraction detail); the two maps
  are checked equal before timing. Target: <= 1 s for the warehouse on one core.
- Incremental: moving one warehouse shelf (RadioTwin.set_obstacles) against a full recompute.
- Lookups: RadioTwin.snr_db per robot against snr_db_batch for 32 robots.
- Link state: per robot per tick, SNR vector + LinkTracker.step, and the AP process's whole
  ApCore.handle_truth (freshness, tracker, LinkEntry record). Target: <= 20 us.

Prints one line per figure and a JSON summary on the last line.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable

import numpy as np
from machine import print_machine

from ap_emulator.core import ApCore
from proto.messages import RobotTruth
from proto.stamp import Stamper
from twin import rf
from twin.link import LinkTracker
from twin.replay import RadioTwin
from twin.rfdata import RadioMap
from twin.scenario import load_scenario, with_robot_count
from twin.seeds import stream


def best_of(fn: Callable[[], object], repeat: int = 5, number: int = 1) -> float:
    """Best wall time of `repeat` runs of `number` calls, per call, in seconds."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def unpruned_obstacle_loss_db(scenario, xs_m, ys_m, boxes, params) -> np.ndarray:
    """Baseline: every (AP, point) pair through the diffraction detail, no exact skip."""
    pairs = rf._pairs(scenario.aps, xs_m, ys_m, params)
    out = np.zeros((len(boxes), len(scenario.aps), xs_m.size, ys_m.size))
    own_all = np.ones(pairs.ax_m.size, dtype=bool)
    for k, box in enumerate(boxes):
        own = (
            (pairs.rx_m >= box.x_min_m)
            & (pairs.rx_m <= box.x_max_m)
            & (pairs.ry_m >= box.y_min_m)
            & (pairs.ry_m <= box.y_max_m)
        )
        loss = rf._box_loss_detail_db(pairs, box, params)
        out[k] = np.where(own & own_all, 0.0, loss).reshape(len(scenario.aps), xs_m.size, ys_m.size)
    return out


def bench_maps(results: dict[str, float]) -> None:
    for name in ("s2", "warehouse"):
        sc = load_scenario(name)
        params = rf.PropagationParams()
        xs, ys = rf.grid_axes(sc.map, sc.rf.grid_spacing_m)
        fast = rf.obstacle_loss_db(sc.aps, xs, ys, sc.obstacles, params)
        slow = unpruned_obstacle_loss_db(sc, xs, ys, sc.obstacles, params)
        # the skip is exact: a pair it skips has J(v) = 0 on all three routes
        assert np.allclose(fast, slow, atol=1e-9), f"{name}: pruned and unpruned shelf loss differ"
        t_map = best_of(lambda sc=sc: rf.mean_snr_map_db(sc), repeat=3 if name == "warehouse" else 20)

        def base(sc=sc, xs=xs, ys=ys, params=params) -> None:
            free = rf.free_terms(sc.aps, sc.map, xs, ys, params)
            rf.combine_snr_db(free, unpruned_obstacle_loss_db(sc, xs, ys, sc.obstacles, params), params)

        t_base = best_of(base, repeat=2 if name == "warehouse" else 20)
        n = xs.size * ys.size
        print(
            f"map {name:<9}: {n:5d} points x {len(sc.aps)} APs, {len(sc.obstacles):2d} shelves: "
            f"{t_map * 1e3:8.2f} ms (unpruned baseline {t_base * 1e3:8.2f} ms, x{t_base / t_map:.1f})"
        )
        results[f"map_{name}_ms"] = t_map * 1e3
        results[f"map_{name}_unpruned_ms"] = t_base * 1e3
    print(f"  warehouse map target <= 1000 ms: {results['map_warehouse_ms'] / 1000.0:.2f} of the budget")


def bench_load(results: dict[str, float]) -> None:
    """Loading a shipped campaign: the vectorised parser against the per-line checks."""
    from pathlib import Path

    from twin import rfdata

    sc = load_scenario("s2")
    text = Path(sc.rf.data).read_text()
    body = text.split("snr_db\n", 1)[1]
    t_fast = best_of(lambda: rfdata.load_csv(sc.rf.data, sc), repeat=10)
    t_slow = best_of(lambda: rfdata._parse_lines(Path(sc.rf.data), {}, body, 12, sc), repeat=5)
    print(
        f"load s2.csv (18,480 rows): {t_fast * 1e3:6.1f} ms (per-line baseline {t_slow * 1e3:6.1f} ms, "
        f"x{t_slow / t_fast:.1f})"
    )
    results["load_s2_ms"] = t_fast * 1e3


def bench_radio_twin_start(results: dict[str, float]) -> None:
    """What an AP process or the env pays at start for a modelled map with 120 faded samples."""
    wh = load_scenario("warehouse")
    t_new = best_of(lambda: RadioTwin(wh, stream(wh.seed, "rf", "map")), repeat=2)
    t_old = best_of(
        lambda: RadioTwin(wh, measured=RadioMap.from_model(wh, wh.obstacles, stream(wh.seed, "rf", "map"))),
        repeat=2,
    )
    print(
        f"warehouse RadioTwin start (map + 120 faded samples): {t_new * 1e3:8.1f} ms "
        f"(baseline: RadioMap.from_model then RadioTwin, {t_old * 1e3:8.1f} ms, x{t_old / t_new:.2f})"
    )
    results["radio_twin_start_warehouse_ms"] = t_new * 1e3


def bench_incremental(results: dict[str, float]) -> None:
    wh = load_scenario("warehouse")
    twin = RadioTwin(wh, np.random.default_rng(0))
    shelves = list(wh.obstacles)
    offsets = iter(np.linspace(0.1, 0.9, 1000))

    def move_one() -> None:
        moved = list(shelves)
        moved[7] = dataclasses.replace(shelves[7], cy_m=shelves[7].cy_m + float(next(offsets)))
        twin.set_obstacles(moved)
        assert twin.recomputed_boxes == 1

    t_move = best_of(move_one, repeat=5)
    t_full = best_of(lambda: rf.mean_snr_map_db(wh), repeat=3)
    print(
        f"warehouse, one shelf moved: {t_move * 1e3:8.2f} ms incremental vs {t_full * 1e3:8.2f} ms full "
        f"(x{t_full / t_move:.1f})"
    )
    results["move_one_shelf_ms"] = t_move * 1e3


def bench_lookups(results: dict[str, float]) -> None:
    twin = RadioTwin(load_scenario("s2"))
    rng = np.random.default_rng(1)
    xy = rng.uniform((-2.5, -1.5), (2.5, 1.5), size=(32, 2))
    n = 2000

    def single() -> None:
        for x, y in xy:
            twin.snr_db(float(x), float(y), rng)

    t_single = best_of(single, repeat=5, number=n // 32) / 32
    t_batch = best_of(lambda: twin.snr_db_batch(xy, rng), repeat=5, number=n // 32) / 32
    print(
        f"snr lookup (S2, 2 APs): {1 / t_single:12,.0f} /s per call ({t_single * 1e6:.2f} us); "
        f"batch of 32: {1 / t_batch:12,.0f} robots/s (x{t_single / t_batch:.1f})"
    )
    results["snr_lookups_per_s"] = 1 / t_single
    results["snr_batch_robots_per_s"] = 1 / t_batch


def bench_link_state(results: dict[str, float]) -> None:
    sc = with_robot_count(load_scenario("s2"), 1)
    twin = RadioTwin(sc)
    tracker = LinkTracker(sc.aps, sc.dt_s, sc.rf.outage_db)
    rng = stream(sc.seed, "rf", "r0")
    tick = iter(range(10**9))

    def pure() -> None:
        t = next(tick)
        tracker.step(t, twin.snr_db(0.3, -0.4, rng), t // 50 % 2)

    t_pure = best_of(pure, repeat=5, number=5000)
    core = ApCore(sc, "ap1", "bench", Stamper("bench", "ap1", 1), radio=twin)
    robot = Stamper("bench", "r0", 1)
    truths = [
        RobotTruth(
            h=robot.header(t, "truth"), robot_id="r0", x_m=0.3, y_m=-0.4, yaw_rad=0.0, lv_mps=0.0,
            av_radps=0.0, collided=False, reached=False, ap_id="ap1" if t // 50 % 2 else "ap2",
        )
        for t in range(30000)
    ]  # fmt: skip
    it = iter(truths)
    t_core = best_of(lambda: core.handle_truth(next(it), 0.0), repeat=5, number=5000)
    print(
        f"link state per robot per tick: {t_pure * 1e6:6.2f} us (SNR vector + LinkTracker), "
        f"{t_core * 1e6:6.2f} us in the AP (+ freshness, LinkEntry); target 20 us: "
        f"{t_core * 1e6 / 20.0:.2f} of the budget"
    )
    results["link_state_us"] = t_pure * 1e6
    results["ap_handle_truth_us"] = t_core * 1e6


def main() -> None:
    print_machine()  # CPU, kernels and matmul paths first: the figures compare on one kind of CPU
    results: dict[str, float] = {}
    bench_maps(results)
    bench_load(results)
    bench_radio_twin_start(results)
    bench_incremental(results)
    bench_lookups(results)
    bench_link_state(results)
    print(json.dumps({k: round(v, 3) for k, v in results.items()}))


if __name__ == "__main__":
    main()
