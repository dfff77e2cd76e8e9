"""The one default blueprint of a recording (one view a user opens, sent with the data): the map with a heat-map tab per AP on
the left; link plots, edge plots, fleet statistics and the text log on the right."""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from scenarios.rerun.paths import TICK, heatmap_path, robot_path
from scenarios.rerun.scene import SceneInfo


def default_blueprint(scene: SceneInfo, robot_ids: Sequence[str] | None = None) -> rrb.Blueprint:
    """The one default blueprint: map with heat-map tabs, link plots, edge plots, log."""
    rids = list(robot_ids) if robot_ids is not None else [r.id for r in scene.robots]
    x0, x1, y0, y1 = scene.bounds_m
    pad = 0.3
    # The map views use "/" as origin so that the y flip on "world" applies; their y range is
    # therefore the negated one.
    bounds = rrb.VisualBounds2D(x_range=[x0 - pad, x1 + pad], y_range=[-y1 - pad, -y0 + pad])
    hide_maps = [f"- {heatmap_path(a.id)}" for a in scene.aps]
    map_view = rrb.Spatial2DView(
        origin="/", contents=["+ world/**", *hide_maps], name="map", visual_bounds=bounds
    )
    heat_views = [
        rrb.Spatial2DView(
            origin="/",
            contents=[
                "+ world/**",
                *[h for h in hide_maps if h != f"- {heatmap_path(a.id)}"],
                # Entity filters take no wildcard inside a path: name each robot's sensor hits.
                *[f"- {robot_path(r, part)}" for r in rids for part in ("laser", "camera")],
            ],
            name=f"SNR {a.id}",
            visual_bounds=bounds,
        )
        for a in scene.aps
    ]
    snr_view = rrb.TimeSeriesView(
        origin="/", contents=[f"+ links/{r}/snr/**" for r in rids], name="SNR per AP (dB)"
    )
    link_view = rrb.TimeSeriesView(
        origin="/",
        contents=[f"+ links/{r}/{p}" for r in rids for p in ("assoc", "outage", "handover")],
        name="association / outage / handover",
    )
    gate_view = rrb.TimeSeriesView(
        origin="/",
        contents=[f"+ links/{r}/{p}" for r in rids for p in ("dropped", "delayed")],
        name="frames dropped / delayed by the gate",
    )
    edge_view = rrb.TimeSeriesView(
        origin="/", contents=["+ edge/similarity", "+ edge/trigger"], name="similarity and trigger"
    )
    pose_view = rrb.TimeSeriesView(
        origin="/",
        contents=["+ edge/pose_error/**", "+ edge/odom_error/**"],
        name="pose error vs truth (m): corrected / odometry",
    )
    reward_view = rrb.TimeSeriesView(
        origin="/", contents=["+ edge/reward/**", "+ stats/avg_reward"], name="reward"
    )
    counts_view = rrb.TimeSeriesView(
        origin="/",
        contents=["+ stats/collisions", "+ stats/avg_steps", "+ stats/trials", "+ edge/steps/**"],
        name="collisions and steps",
    )
    ratios_view = rrb.TimeSeriesView(
        origin="/",
        contents=["+ stats/share/**", "+ stats/outage_ratio", "+ stats/handovers_per_trial"],
        name="AP share, outage ratio, handovers per trial",
    )
    log_view = rrb.TextLogView(origin="/", contents=["+ log/**"], name="edge events and errors")
    left = rrb.Vertical(map_view, rrb.Tabs(*heat_views, name="SNR heat maps"), row_shares=[3.0, 2.0])
    right = rrb.Vertical(
        rrb.Horizontal(snr_view, link_view),
        rrb.Horizontal(edge_view, pose_view, reward_view),
        rrb.Horizontal(counts_view, ratios_view, gate_view),
        log_view,
        row_shares=[1.0, 1.0, 1.0, 1.0],
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[1.2, 1.0]),
        rrb.TimePanel(timeline=TICK, expanded=False),
        collapse_panels=True,
    )
