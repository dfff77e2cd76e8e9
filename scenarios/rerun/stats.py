"""Running per-robot and fleet state behind the recording's paths and stats/* series (the
quantities of the paper's Tables 5 and 6: steps, reward, collisions, AP share, outage ratio,
handovers), kept by `VizLogger` from the frames that crossed the network."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class RobotTrack:
    """One robot as the recording follows it: its trial, path, reward so far and gate counts."""

    trial_start_tick: int | None = None
    last_tick: int = -1
    collided: bool = False
    reached: bool = False
    ap_id: str = ""
    path: list[tuple[float, float]] = field(default_factory=list)
    path_dirty: bool = False
    path_logged_tick: int = -(10**9)
    reward_sum: float = 0.0
    dropped: int = 0
    delayed: int = 0
    reached_tick: int = -1
    watchdog: bool = False
    truths: dict[int, tuple[float, float]] = field(default_factory=dict)  # recent ticks' true x, y


@dataclass
class FleetStats:
    """Running totals behind the stats/* series (Tables 5 and 6 quantities), over all robots."""

    collisions: int = 0
    trials_done: int = 0
    steps_done: int = 0
    reward_done: float = 0.0
    handovers: int = 0
    truth_ticks: int = 0
    ticks_on_ap: dict[str, int] = field(default_factory=dict)
    assoc_links: int = 0
    outage_links: int = 0

    def trials(self, robots_running: int) -> int:
        return self.trials_done + robots_running
