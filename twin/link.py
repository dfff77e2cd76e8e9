"""Link rules: outage (Eq. 12) and handover delay, one small state machine per robot.

Shared by the live AP/edge processes and the in-process training environment, so that a policy
trained in the twin meets the same link behaviour when deployed.

Timing contract (the edge's frame gate and the training env rely on exactly this):

- `step(tick, snr_db, assoc)` is called once per tick with the AP the robot is associated with
  *during* that tick (the edge's choice takes effect on the tick it is first passed).
- The first call fixes the initial association without a handover (the robot starts connected,
  Sec. 5.1), unless the tracker was built with a different `initial_assoc`.
- When `assoc` differs from the previous call's, a handover starts at this tick: `handover` is
  True on this tick only; the link is unusable on ticks t, t+1, ..., t+n-1 with
  n = handover_ticks(new AP's handover_delay_s, dt_s); `until_tick` = t+n is the first tick on
  which the handover no longer blocks. A delay of 0 gives n = 0: the switch is free.
- A new switch during a handover restarts the block from the new tick with the new AP's delay.
- `outage` is SNR(assoc) < lambda on this tick (Eq. 12), evaluated for the new AP also while a
  handover is running; `usable` = not outage and not in_handover.
- When no handover is pending, `until_tick` equals `tick` (an outage has no known end: it ends
  when the SNR rises again).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from twin.scenario import ApSpec


def handover_ticks(delay_s: float, dt_s: float) -> int:
    """Ticks a handover blocks the link: ceil(delay / dt), robust to float noise (0.2/0.1 -> 2)."""
    if dt_s <= 0:
        raise ValueError(f"dt_s must be positive, got {dt_s}")
    return max(0, math.ceil(delay_s / dt_s - 1e-9))


def in_outage(snr_db: float, outage_db: float) -> bool:
    """Eq. 12 read as "SNR < lambda => outage".

    The paper prints the inequality the other way round (outage when SNR >= lambda), which would
    put every well-covered robot in outage and contradicts the text of Sec. 4.3.5 and Table 6
    (a larger lambda gives more outage); it is a typo.
    """
    return snr_db < outage_db


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """One robot's link on one tick (the payload of `darwin/<run>/ap/<aid>/link/<rid>`)."""

    tick: int
    snr_db: np.ndarray  # (n_ap,) this tick's SNR of every AP at the robot, read-only
    assoc: int  # index of the associated AP (ApSpec order)
    outage: bool  # SNR of the associated AP < lambda (Eq. 12)
    in_handover: bool  # the association changed less than its handover delay ago
    until_tick: int  # first tick on which the handover no longer blocks (== tick if none pending)
    handover: bool  # a switch started on this tick

    @property
    def usable(self) -> bool:
        return not (self.outage or self.in_handover)

    @property
    def assoc_snr_db(self) -> float:
        return float(self.snr_db[self.assoc])


class LinkTracker:
    """Outage and handover state of one robot's link (see the module docstring for the timing)."""

    __slots__ = ("_block_ticks", "_n_ap", "outage_db", "dt_s", "_assoc", "_until", "_last_tick")

    def __init__(
        self, aps: Sequence[ApSpec], dt_s: float, outage_db: float, initial_assoc: int | None = None
    ):
        if not aps:
            raise ValueError("at least one AP is required")
        self._block_ticks = tuple(handover_ticks(a.handover_delay_s, dt_s) for a in aps)
        self._n_ap = len(aps)
        self.dt_s = dt_s
        self.outage_db = outage_db
        self._assoc: int | None = None
        self._until = 0
        self._last_tick: int | None = None
        self.reset(initial_assoc)

    def reset(self, initial_assoc: int | None = None) -> None:
        """Forget the history; the next step's association is the initial one unless given here."""
        if initial_assoc is not None:
            self._check_assoc(initial_assoc)
        self._assoc = initial_assoc
        self._until = 0
        self._last_tick = None

    @property
    def assoc(self) -> int | None:
        return self._assoc

    def handover_ticks(self, ap_index: int) -> int:
        return self._block_ticks[ap_index]

    def step(self, tick: int, snr_db: np.ndarray, assoc_index: int) -> LinkStatus:
        """Advance to `tick` with this tick's SNR per AP and association; return the link status."""
        if self._last_tick is not None and tick <= self._last_tick:
            raise ValueError(f"tick {tick} does not advance past {self._last_tick}")
        if type(assoc_index) is not int or not 0 <= assoc_index < self._n_ap:
            self._check_assoc(assoc_index)  # the full check (numpy ints, bools, range) off the common path
        snr = np.array(snr_db, dtype=float)  # a copy: the status must not change under the caller
        if snr.shape != (self._n_ap,):
            raise ValueError(f"snr_db has shape {snr.shape}; expected ({self._n_ap},)")
        snr.setflags(write=False)  # flags.writeable = False without building a flags object
        switched = self._assoc is not None and assoc_index != self._assoc
        if switched:
            self._until = tick + self._block_ticks[assoc_index]
        self._assoc = assoc_index
        self._last_tick = tick
        in_handover = tick < self._until
        # positional: a frozen dataclass built with keywords costs twice as much (once per robot-tick)
        return LinkStatus(
            tick,
            snr,
            assoc_index,
            bool(snr[assoc_index] < self.outage_db),  # outage, Eq. 12, see in_outage()
            in_handover,
            self._until if in_handover else tick,  # until_tick
            switched,  # handover
        )

    def _check_assoc(self, assoc_index: int) -> None:
        if isinstance(assoc_index, bool) or not 0 <= int(assoc_index) < self._n_ap:
            raise ValueError(f"assoc index {assoc_index!r} out of range for {self._n_ap} APs")


def roam_ticks(roam_after_s: float, dt_s: float) -> int:
    """Ticks of consecutive outage after which the radio roams: ceil(roam_after_s / dt_s), 0 = never.

    Float noise is absorbed as in `handover_ticks` (1.0 / 0.1 -> 10). A positive delay shorter than
    one tick still needs one tick of outage (the radio cannot roam before it measured a bad link).
    """
    if dt_s <= 0:
        raise ValueError(f"dt_s must be positive, got {dt_s}")
    if not math.isfinite(roam_after_s) or roam_after_s < 0:
        raise ValueError(f"roam_after_s must be a finite number >= 0, got {roam_after_s}")
    if roam_after_s == 0:
        return 0
    return max(1, math.ceil(roam_after_s / dt_s - 1e-9))


class RoamRule:
    """Client-side roaming of one robot's radio, the same rule in the robot and the env.

    An 802.11 station re-associates by itself after a few beacon intervals with a bad link; without
    this a robot whose AP is in outage (Eq. 12) can never be moved off it (the edge's command, which
    carries the AP, cannot reach it). Tick order, per tick t of the robot:

    1. the radio's association for t is fixed first: the AP of a command applied at t (the edge's
       choice wins when it can be delivered), else the roam decided at t - 1, else the previous one;
    2. the robot moves; the SNR vector of tick t is drawn at its true pose from the replay stream
       `twin.seeds.stream(seed, "rf", rid)`, the very draw every AP makes for tick t (the station
       hears the beacons the APs' links are made of: same seed, same numbers);
    3. `observe(assoc_t, snr_t)` counts consecutive ticks on which the associated AP is in outage
       (SNR < lambda, Eq. 12); a change of association restarts the count. When the count reaches
       `roam_after_ticks` it returns the AP with the highest SNR of tick t if that AP is not in
       outage (ties: the first), which becomes the association of tick t + 1 (step 1) and starts a
       normal handover there (`LinkTracker`); if every AP is in outage it returns None, and the
       count goes on, so the radio tries again on the next tick.

    `roam_after_ticks == 0` turns roaming off: `observe` always returns None (the paper's literal
    Sec. 4.3.5: an outage only holds the last action). Pure and deterministic: equal inputs give
    equal decisions, which is what keeps the live robot and `edge.env` identical.
    """

    __slots__ = ("roam_after_ticks", "outage_db", "_assoc", "_count")

    def __init__(self, roam_after_ticks: int, outage_db: float):
        if type(roam_after_ticks) is not int or roam_after_ticks < 0:
            raise ValueError(f"roam_after_ticks must be an int >= 0, got {roam_after_ticks!r}")
        self.roam_after_ticks = roam_after_ticks
        self.outage_db = float(outage_db)
        self._assoc: int | None = None
        self._count = 0

    @classmethod
    def for_scenario(cls, scenario, outage_db: float | None = None) -> RoamRule:
        """The rule of the scenario's radio ([rf] roam_after_s and lambda, unless `outage_db` is given)."""
        rf = scenario.rf
        return cls(
            roam_ticks(rf.roam_after_s, scenario.dt_s), rf.outage_db if outage_db is None else outage_db
        )

    @property
    def enabled(self) -> bool:
        return self.roam_after_ticks > 0

    @property
    def outage_ticks(self) -> int:
        """Consecutive outage ticks counted on the current association."""
        return self._count

    def reset(self) -> None:
        self._assoc = None
        self._count = 0

    def observe(self, assoc_index: int, snr_db: Sequence[float]) -> int | None:
        """Tick t's association and SNR per AP -> the AP to roam to from tick t + 1, or None."""
        if not self.roam_after_ticks:
            return None
        if assoc_index != self._assoc:
            self._assoc = assoc_index
            self._count = 0
        lam = self.outage_db
        if not snr_db[assoc_index] < lam:  # Eq. 12, as in_outage()
            self._count = 0
            return None
        self._count += 1
        if self._count < self.roam_after_ticks:
            return None
        best = max(range(len(snr_db)), key=snr_db.__getitem__)  # argmax, ties: the first
        if snr_db[best] < lam:
            return None  # every AP is in outage: stay, keep counting, try again next tick
        return best


def boot_ap_index(mean_snr_db: np.ndarray) -> int:
    """The AP a robot's radio associates with when it starts: the strongest one (ties: the first).

    A Wi-Fi client joins the AP with the strongest beacon; associating with the *closest* AP instead
    left the shipped S1, S3 and S4 robots in a permanent outage at their start (closest AP 9.3-9.7 dB
    < lambda = 10 dB, while the other AP gives 13.6-14.7 dB), so no command could ever reach them.
    """
    return int(np.argmax(np.asarray(mean_snr_db, dtype=np.float64)))


def boot_ap_ids(scenario) -> dict[str, str]:
    """Each robot's `boot_ap_index` at its start, on the scenario's radio map (the map every process
    builds from the seed's "rf"/"map" stream), as AP ids. One map build for all robots."""
    from twin.replay import RadioTwin  # local: replay is heavy and link rules need it only here
    from twin.seeds import stream

    if not scenario.aps:
        return {r.id: "" for r in scenario.robots}
    radio = RadioTwin(scenario, stream(scenario.seed, "rf", "map"))
    return {
        r.id: scenario.aps[boot_ap_index(radio.mean_snr_db(r.start.x_m, r.start.y_m))].id
        for r in scenario.robots
    }
