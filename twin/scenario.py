"""Scenario files: TOML parsed into frozen dataclasses, with errors that name file, key and range.

The scenario is the one description of a run that every process reads: the world keeper, the APs,
the robots, the edge and the in-process training environment. It lives in `twin/` (not
`scenarios/`) because the process shells import it and dependencies point one way
(proto <- twin <- shells <- scenarios); the `.toml` files themselves ship in `scenarios/`.

Obstacles are axis-aligned boxes: the paper's shelves stand square to the walls (Fig. 7), and
Module 1's min/max box (Sec. 4.1.1) is axis-aligned too.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from twin.scenario_reader import _Reader

AP_STRATEGIES = ("closest", "best", "learned")


class ScenarioError(ValueError):
    """A scenario file is invalid. `problems` holds one line per problem."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


@dataclass(frozen=True)
class Pose2D:
    x_m: float
    y_m: float
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class Point2D:
    x_m: float
    y_m: float


@dataclass(frozen=True)
class Wall:
    """A wall segment, infinitely thin for sensing and a thin static segment in pymunk."""

    x1_m: float
    y1_m: float
    x2_m: float
    y2_m: float


@dataclass(frozen=True)
class Box:
    """An axis-aligned obstacle: centre and full extents (w along x, h along y)."""

    id: str
    cx_m: float
    cy_m: float
    w_m: float
    h_m: float
    height_m: float = 0.88  # Sec. 5.1: the shelves are 0.56 x 0.77 x 0.88 m

    @property
    def x_min_m(self) -> float:
        return self.cx_m - self.w_m / 2

    @property
    def x_max_m(self) -> float:
        return self.cx_m + self.w_m / 2

    @property
    def y_min_m(self) -> float:
        return self.cy_m - self.h_m / 2

    @property
    def y_max_m(self) -> float:
        return self.cy_m + self.h_m / 2


@dataclass(frozen=True)
class MapSpec:
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    walls: tuple[Wall, ...] = ()  # interior walls; the four boundary walls are implied

    def boundary_walls(self) -> tuple[Wall, ...]:
        x0, x1, y0, y1 = self.x_min_m, self.x_max_m, self.y_min_m, self.y_max_m
        return (Wall(x0, y0, x1, y0), Wall(x1, y0, x1, y1), Wall(x1, y1, x0, y1), Wall(x0, y1, x0, y0))

    def all_walls(self) -> tuple[Wall, ...]:
        return self.boundary_walls() + self.walls

    def contains(self, x_m: float, y_m: float, margin_m: float = 0.0) -> bool:
        return (
            self.x_min_m + margin_m <= x_m <= self.x_max_m - margin_m
            and self.y_min_m + margin_m <= y_m <= self.y_max_m - margin_m
        )


@dataclass(frozen=True)
class RobotModel:
    """TurtleBot3 Burger-like robot; defaults from the TurtleBot3 datasheet and its DDPG code."""

    radius_m: float = 0.105  # TurtleBot3 Burger footprint
    lv_max_mps: float = 0.22  # TurtleBot3 Burger max linear speed
    av_max_radps: float = 2.84  # TurtleBot3 Burger max angular speed
    target_radius_m: float = 0.2  # arrival radius (TurtleBot3 DDPG stage code)
    cmd_timeout_s: float = 1.0  # watchdog: stop after this long without any command
    laser_noise_m: float = 0.01  # LDS-01 ranging noise, 1 sigma
    camera_columns: int = 1920  # RealSense R200 colour width
    camera_noise_m: float = 0.0  # optional depth noise, 1 sigma
    odom_lin_noise: float = 0.01  # odometry: relative linear speed noise, 1 sigma
    odom_ang_noise: float = 0.01  # odometry: relative angular speed noise, 1 sigma
    odom_yaw_drift_radps: float = 0.0005  # odometry: gyro bias (IMU drift)


@dataclass(frozen=True)
class RobotSpec:
    id: str
    start: Pose2D
    target: Point2D


@dataclass(frozen=True)
class ApSpec:
    id: str
    x_m: float
    y_m: float
    height_m: float
    freq_ghz: float = 5.0  # Sec. 5.1: USRP X310 APs on 5.00 and 5.01 GHz
    bandwidth_mhz: float = 10.0  # Sec. 5.1: 10 MHz
    tx_power_dbm: float = 0.0
    # Mishra, Shin, Arbaugh, "An Empirical Analysis of the IEEE 802.11 MAC Layer Handoff Process"
    # (ACM CCR 2003) measured 53-420 ms per handoff, dominated by probing; 0.2 s is a typical value.
    handover_delay_s: float = 0.2


@dataclass(frozen=True)
class RfSpec:
    data: Path | None = None  # measurement CSV; None means the propagation model computes the map
    grid_spacing_m: float = 0.5  # Sec. 5.1: 0.5 m measurement grid
    outage_db: float = 10.0  # lambda, Sec. 5.5 (Table 6 default row)
    # Client-side roaming (twin.link.RoamRule): after this long with the associated AP in outage the
    # robot's radio re-associates by itself to the strongest AP it hears, as an 802.11 station does
    # after a few bad beacon intervals. 0 = off: the paper's literal Sec. 4.3.5, where an outage
    # only holds the last action (and a robot parked in a dead zone stays there).
    roam_after_s: float = 1.0


@dataclass(frozen=True)
class RewardSpec:
    omega: float = 1.0  # Eq. 6 network weight (Table 5 uses omega = 1)
    kappa: float = 1.0  # Eq. 10 handover weight (Table 5 uses kappa = 1)
    # The learned AP strategy's reward cost per handover, on top of Eq. 10's Phi (our addition,
    # edge.policy.HandoverRule.handover_weight; closest / best never read it). Per floor: 2 met
    # S4's learned AP target on 3 of 3 seeds, on S2 it cost steps (docs/notes/2026-12-25-handover-cost.md)
    handover_weight: float = 0.0


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str  # file path (or "<string>") the scenario came from, for error messages
    seed: int
    dt_s: float
    max_steps: int
    map: MapSpec
    obstacles: tuple[Box, ...]
    aps: tuple[ApSpec, ...]
    robots: tuple[RobotSpec, ...]
    robot_model: RobotModel = field(default_factory=RobotModel)
    rf: RfSpec = field(default_factory=RfSpec)
    reward: RewardSpec = field(default_factory=RewardSpec)
    ap_strategy: str = "best"
    description: str = ""

    def ap(self, ap_id: str) -> ApSpec:
        for ap in self.aps:
            if ap.id == ap_id:
                return ap
        raise KeyError(f"{self.source}: no AP {ap_id!r}; known: {[a.id for a in self.aps]}")

    def robot(self, robot_id: str) -> RobotSpec:
        for robot in self.robots:
            if robot.id == robot_id:
                return robot
        raise KeyError(f"{self.source}: no robot {robot_id!r}; known: {[r.id for r in self.robots]}")

    def with_obstacles(self, obstacles: tuple[Box, ...]) -> Scenario:
        return replace(self, obstacles=tuple(obstacles))


def with_robot_count(
    sc: Scenario, count: int, clearance_m: float = 0.35, spacing_m: float = 0.25
) -> Scenario:
    """The scenario with exactly `count` robots: the first `count` of the file, then extra robots.

    Extra robots `r<i>` get a start and a target on free floor (at least `clearance_m` from walls,
    obstacles and every other robot's start and target, start and target as far apart as the
    floor allows among a few seeded draws). Placement is a pure function of the scenario and its
    seed, so every process of a run that is given the same `--robots K` builds the same robots.
    """
    if count < 1:
        raise ValueError(f"{sc.source}: robot count must be at least 1, got {count}")
    if count <= len(sc.robots):
        return replace(sc, robots=sc.robots[:count])
    import numpy as np  # local: scenario parsing itself needs no numpy

    from twin.seeds import stream

    m = sc.map
    xs = np.arange(m.x_min_m + clearance_m, m.x_max_m - clearance_m + 1e-9, spacing_m)
    ys = np.arange(m.y_min_m + clearance_m, m.y_max_m - clearance_m + 1e-9, spacing_m)
    gx, gy = np.meshgrid(xs, ys)
    cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
    free = np.ones(len(cells), dtype=bool)
    for b in sc.obstacles:
        dx = np.maximum(np.maximum(b.x_min_m - cells[:, 0], cells[:, 0] - b.x_max_m), 0.0)
        dy = np.maximum(np.maximum(b.y_min_m - cells[:, 1], cells[:, 1] - b.y_max_m), 0.0)
        free &= np.hypot(dx, dy) >= clearance_m
    taken = [(r.start.x_m, r.start.y_m) for r in sc.robots] + [
        (r.target.x_m, r.target.y_m) for r in sc.robots
    ]
    ids = {r.id for r in sc.robots}
    robots = list(sc.robots)
    i = 0
    while len(robots) < count:
        rid = f"r{i}"
        i += 1
        if rid in ids:
            continue
        ok = free.copy()
        for tx, ty in taken:
            ok &= np.hypot(cells[:, 0] - tx, cells[:, 1] - ty) >= 2.0 * clearance_m
        pool = cells[ok]
        if len(pool) < 2:
            raise ValueError(f"{sc.source}: no free floor left for robot {rid} ({count} robots requested)")
        rng = stream(sc.seed, "robots", rid)
        start = pool[rng.integers(len(pool))]
        far = pool[np.hypot(pool[:, 0] - start[0], pool[:, 1] - start[1]) >= 2.0 * clearance_m]
        if len(far) == 0:
            raise ValueError(f"{sc.source}: no free floor left for robot {rid}'s target")
        draws = far[rng.integers(len(far), size=8)]
        target = draws[np.argmax(np.hypot(draws[:, 0] - start[0], draws[:, 1] - start[1]))]
        yaw = math.atan2(target[1] - start[1], target[0] - start[0])
        robots.append(
            RobotSpec(
                rid,
                Pose2D(float(start[0]), float(start[1]), yaw),
                Point2D(float(target[0]), float(target[1])),
            )
        )
        taken += [(float(start[0]), float(start[1])), (float(target[0]), float(target[1]))]
        ids.add(rid)
    return replace(sc, robots=tuple(robots))


# ---------------------------------------------------------------------------------------------
# Parsing. A small reader (twin.scenario_reader) collects every problem instead of stopping at the
# first one, so that `darwin scenario check` prints one line per problem.


_LIMIT_M = 10_000.0  # no floor is larger than 10 km
_TOP_KEYS = {"scenario", "map", "robot", "robots", "obstacles", "aps", "rf", "reward", "network"}


def parse_scenario(text: str, source: str = "<string>", base_dir: Path | None = None) -> Scenario:
    """Parse scenario TOML text. Raises ScenarioError listing every problem found."""
    r = _Reader(source)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"{source}: not valid TOML: {exc}"]) from None
    r.unknown(doc, "", _TOP_KEYS)

    head = r.table(doc, "scenario", "", {"name", "description", "seed", "dt_s", "max_steps"})
    name = r.string(head, "name", "scenario", "unnamed")
    description = head.get("description", "")
    if not isinstance(description, str):
        r.fail("scenario.description", "expected a string")
        description = ""
    seed = r.integer(head, "seed", "scenario", 0, 0, 2**63 - 1)
    dt_s = r.number(head, "dt_s", "scenario", 0.1, 0.001, 1.0)  # TurtleBot3 DDPG control period
    max_steps = r.integer(head, "max_steps", "scenario", 2000, 1, 10_000_000)  # Sec. 5.2

    map_doc = r.table(doc, "map", "", {"x_min_m", "x_max_m", "y_min_m", "y_max_m", "walls"})
    x_min = r.number(map_doc, "x_min_m", "map", None, -_LIMIT_M, _LIMIT_M)
    x_max = r.number(map_doc, "x_max_m", "map", None, -_LIMIT_M, _LIMIT_M)
    y_min = r.number(map_doc, "y_min_m", "map", None, -_LIMIT_M, _LIMIT_M)
    y_max = r.number(map_doc, "y_max_m", "map", None, -_LIMIT_M, _LIMIT_M)
    if x_max <= x_min:
        r.fail("map.x_max_m", f"bad value {x_max!r}: must be greater than map.x_min_m = {x_min!r}")
    if y_max <= y_min:
        r.fail("map.y_max_m", f"bad value {y_max!r}: must be greater than map.y_min_m = {y_min!r}")
    walls = []
    for i, w in enumerate(r.array(map_doc, "walls", "map", 10_000)):
        p = f"map.walls[{i}]"
        r.unknown(w, p, {"x1_m", "y1_m", "x2_m", "y2_m"})
        wall = Wall(*(r.number(w, k, p, None, -_LIMIT_M, _LIMIT_M) for k in ("x1_m", "y1_m", "x2_m", "y2_m")))
        if (wall.x1_m, wall.y1_m) == (wall.x2_m, wall.y2_m):
            r.fail(p, "zero-length wall")
        walls.append(wall)
    map_spec = MapSpec(x_min, x_max, y_min, y_max, tuple(walls))
    span = max(x_max - x_min, y_max - y_min, 1e-3)

    rm = RobotModel()
    rm_doc = r.table(doc, "robot", "", set(RobotModel.__dataclass_fields__))
    robot_model = RobotModel(
        radius_m=r.number(rm_doc, "radius_m", "robot", rm.radius_m, 0.01, 2.0),
        lv_max_mps=r.number(rm_doc, "lv_max_mps", "robot", rm.lv_max_mps, 0.01, 10.0),
        av_max_radps=r.number(rm_doc, "av_max_radps", "robot", rm.av_max_radps, 0.01, 20.0),
        target_radius_m=r.number(rm_doc, "target_radius_m", "robot", rm.target_radius_m, 0.01, 10.0),
        cmd_timeout_s=r.number(rm_doc, "cmd_timeout_s", "robot", rm.cmd_timeout_s, 0.01, 3600.0),
        laser_noise_m=r.number(rm_doc, "laser_noise_m", "robot", rm.laser_noise_m, 0.0, 1.0),
        camera_columns=r.integer(rm_doc, "camera_columns", "robot", rm.camera_columns, 8, 8192),
        camera_noise_m=r.number(rm_doc, "camera_noise_m", "robot", rm.camera_noise_m, 0.0, 1.0),
        odom_lin_noise=r.number(rm_doc, "odom_lin_noise", "robot", rm.odom_lin_noise, 0.0, 1.0),
        odom_ang_noise=r.number(rm_doc, "odom_ang_noise", "robot", rm.odom_ang_noise, 0.0, 1.0),
        odom_yaw_drift_radps=r.number(
            rm_doc, "odom_yaw_drift_radps", "robot", rm.odom_yaw_drift_radps, -1.0, 1.0
        ),
    )

    obstacles: list[Box] = []
    for i, o in enumerate(r.array(doc, "obstacles", "", 100_000)):
        p = f"obstacles[{i}]"
        r.unknown(o, p, {"id", "cx_m", "cy_m", "w_m", "h_m", "height_m"})
        box = Box(
            id=r.string(o, "id", p, None),
            cx_m=r.number(o, "cx_m", p, None, x_min, x_max),
            cy_m=r.number(o, "cy_m", p, None, y_min, y_max),
            w_m=r.number(o, "w_m", p, None, 0.01, span),
            h_m=r.number(o, "h_m", p, None, 0.01, span),
            height_m=r.number(o, "height_m", p, 0.88, 0.01, 100.0),
        )
        if not (map_spec.contains(box.x_min_m, box.y_min_m) and map_spec.contains(box.x_max_m, box.y_max_m)):
            r.fail(p, f"obstacle {box.id!r} reaches outside the map")
        obstacles.append(box)
    _unique(r, "obstacles", [b.id for b in obstacles])

    aps: list[ApSpec] = []
    d = ApSpec("", 0, 0, 0)
    for i, a in enumerate(r.array(doc, "aps", "", 1000)):
        p = f"aps[{i}]"
        r.unknown(a, p, set(ApSpec.__dataclass_fields__))
        ap = ApSpec(
            id=r.string(a, "id", p, None),
            x_m=r.number(a, "x_m", p, None, x_min, x_max),
            y_m=r.number(a, "y_m", p, None, y_min, y_max),
            height_m=r.number(a, "height_m", p, None, 0.0, 100.0),
            freq_ghz=r.number(a, "freq_ghz", p, d.freq_ghz, 0.4, 100.0),
            bandwidth_mhz=r.number(a, "bandwidth_mhz", p, d.bandwidth_mhz, 1.0, 320.0),
            tx_power_dbm=r.number(a, "tx_power_dbm", p, d.tx_power_dbm, -50.0, 40.0),
            handover_delay_s=r.number(a, "handover_delay_s", p, d.handover_delay_s, 0.0, 60.0),
        )
        aps.append(ap)
    if not aps:
        r.fail("aps", "at least one AP is required")
    _unique(r, "aps", [a.id for a in aps])

    robots: list[RobotSpec] = []
    for i, rb in enumerate(r.array(doc, "robots", "", 1000)):
        p = f"robots[{i}]"
        r.unknown(rb, p, {"id", "start", "target"})
        start = rb.get("start", {})
        target = rb.get("target", {})
        if not isinstance(start, dict) or not isinstance(target, dict):
            r.fail(p, "start and target must be inline tables")
            continue
        r.unknown(start, f"{p}.start", {"x_m", "y_m", "yaw_rad"})
        r.unknown(target, f"{p}.target", {"x_m", "y_m"})
        spec = RobotSpec(
            id=r.string(rb, "id", p, None),
            start=Pose2D(
                r.number(start, "x_m", f"{p}.start", None, x_min, x_max),
                r.number(start, "y_m", f"{p}.start", None, y_min, y_max),
                r.number(start, "yaw_rad", f"{p}.start", 0.0, -math.pi, math.pi),
            ),
            target=Point2D(
                r.number(target, "x_m", f"{p}.target", None, x_min, x_max),
                r.number(target, "y_m", f"{p}.target", None, y_min, y_max),
            ),
        )
        for what, x, y in (
            ("start", spec.start.x_m, spec.start.y_m),
            ("target", spec.target.x_m, spec.target.y_m),
        ):
            if not map_spec.contains(x, y, robot_model.radius_m):
                r.fail(f"{p}.{what}", f"({x}, {y}) is closer than the robot radius to the map boundary")
            for box in obstacles:
                if _circle_hits_box(x, y, robot_model.radius_m, box):
                    r.fail(f"{p}.{what}", f"({x}, {y}) overlaps obstacle {box.id!r}")
        robots.append(spec)
    if not robots:
        r.fail("robots", "at least one robot is required")
    _unique(r, "robots", [rb.id for rb in robots])

    rf_doc = r.table(doc, "rf", "", {"data", "grid_spacing_m", "outage_db", "roam_after_s"})
    data = rf_doc.get("data")
    data_path: Path | None = None
    if data is not None:
        if not isinstance(data, str) or not data:
            r.fail("rf.data", f"bad value {data!r}: expected a path to a measurement CSV")
        else:
            data_path = Path(data) if base_dir is None else (base_dir / data)
            if base_dir is not None and not data_path.is_file():
                r.fail("rf.data", f"file not found: {data_path}")
    rf = RfSpec(
        data=data_path,
        grid_spacing_m=r.number(rf_doc, "grid_spacing_m", "rf", 0.5, 0.01, 100.0),
        outage_db=r.number(rf_doc, "outage_db", "rf", 10.0, -50.0, 100.0),
        roam_after_s=r.number(rf_doc, "roam_after_s", "rf", RfSpec.roam_after_s, 0.0, 3600.0),
    )
    rw_doc = r.table(doc, "reward", "", {"omega", "kappa", "handover_weight"})
    reward = RewardSpec(
        omega=r.number(rw_doc, "omega", "reward", 1.0, 0.0, 100.0),
        kappa=r.number(rw_doc, "kappa", "reward", 1.0, 0.0, 100.0),
        handover_weight=r.number(rw_doc, "handover_weight", "reward", 0.0, 0.0, 100.0),
    )
    net_doc = r.table(doc, "network", "", {"ap_strategy"})
    ap_strategy = r.string(net_doc, "ap_strategy", "network", "best", AP_STRATEGIES)

    if r.problems:
        raise ScenarioError(r.problems)
    return Scenario(
        name=name,
        source=source,
        seed=seed,
        dt_s=dt_s,
        max_steps=max_steps,
        map=map_spec,
        obstacles=tuple(obstacles),
        aps=tuple(aps),
        robots=tuple(robots),
        robot_model=robot_model,
        rf=rf,
        reward=reward,
        ap_strategy=ap_strategy,
        description=description,
    )


def load_scenario(path: str | Path) -> Scenario:
    """Load a scenario file; a bare name like "s2" resolves to the shipped `scenarios/s2.toml`."""
    p = resolve_scenario_path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError([f"{p}: cannot read: {exc}"]) from None
    return parse_scenario(text, source=str(p), base_dir=p.parent)


SHIPPED_DIR = Path(__file__).resolve().parent.parent / "scenarios"


def resolve_scenario_path(path: str | Path) -> Path:
    p = Path(path)
    if p.is_file():
        return p
    shipped = SHIPPED_DIR / f"{str(path).lower()}.toml"
    if p.suffix == "" and shipped.is_file():
        return shipped
    raise ScenarioError([f"{path}: no such scenario file (shipped: {shipped_scenarios()})"])


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in SHIPPED_DIR.glob("*.toml"))


def _unique(r: _Reader, key: str, ids: list[str]) -> None:
    seen: set[str] = set()
    for i in ids:
        if i in seen:
            r.fail(key, f"duplicate id {i!r}")
        seen.add(i)


def _circle_hits_box(x: float, y: float, radius: float, box: Box) -> bool:
    dx = max(box.x_min_m - x, 0.0, x - box.x_max_m)
    dy = max(box.y_min_m - y, 0.0, y - box.y_max_m)
    return dx * dx + dy * dy < radius * radius
