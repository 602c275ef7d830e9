"""A simulated robot controller on the exchange area (inference.robot_link).

It runs a fixed cycle: every ``cycle_s`` it reads the area (never waiting), and when a
new update appears it takes that unit's targets in their visiting order. For each it
solves its own IK of the sent pose, seeded with the sent joints: a pose out of reach,
or a solution that is not the joints sent, is refused, not moved to. It "moves" there
in the time its slowest joint needs at ``joint_speed_deg_s``, and reports the arrival
with the flange pose reached: the target off by the arm's repeatability (ISO 9283's
RP, as a per-axis Gaussian: mixline.robot.repeatability_sigma_mm). A
writer whose heartbeat is older than ``stale_s`` is reported stale (once, and again
when it comes back). The cycle is kept by absolute deadlines, whatever the writer does;
how late each cycle starts (its jitter) is measured.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from inference.robot_link import LinkReader, Slot, Snapshot, heartbeat_age_s
from mixline.robot import Robot, reached_flange

#: A joint's speed when the cell config gives none, deg/s (a mid-size arm's slower axes).
JOINT_SPEED_DEG_S = 120.0


@dataclass
class Arrival:
    """The robot reached a target: the update it came in, when (cycle), and how far the
    flange ended from the asked pose (repeatability)."""

    update: int
    product: str
    target: str
    cycle: int
    move_s: float
    error_mm: float
    T_base_robot_reached: np.ndarray

    def to_json(self) -> dict:
        return {
            "event": "arrived",
            "update": self.update,
            "product": self.product,
            "target": self.target,
            "cycle": self.cycle,
            "move_s": round(self.move_s, 4),
            "error_mm": round(self.error_mm, 4),
        }


#: Jitter histogram: 10 us bins up to 100 ms, then one bin for anything later.
JITTER_BIN_S = 1e-5
JITTER_BINS = 10_000
#: Arrivals kept in the report (the count has them all).
KEPT_ARRIVALS = 1000


@dataclass
class SimReport:
    """What a run did: cycles, busy reads, overruns, the cycles' jitter (how late each
    started, s, as a fixed histogram: the report's size does not grow with the run),
    arrivals (the last KEPT_ARRIVALS, and their count), refusals and stale episodes."""

    cycles: int = 0
    busy_reads: int = 0
    overruns: int = 0
    jitter_counts: np.ndarray = field(default_factory=lambda: np.zeros(JITTER_BINS + 1, np.int64))
    jitter_max_s: float = 0.0
    arrivals: deque = field(default_factory=lambda: deque(maxlen=KEPT_ARRIVALS))
    arrived: int = 0
    refused: int = 0
    stale_events: int = 0

    def late(self, seconds: float) -> None:
        """Count one cycle that started ``seconds`` after its deadline."""
        self.jitter_counts[min(int(seconds / JITTER_BIN_S), JITTER_BINS)] += 1
        self.jitter_max_s = max(self.jitter_max_s, seconds)

    def jitter_percentile_ms(self, q: float) -> float:
        """The q-th percentile of the jitter, ms (to the bin's upper edge)."""
        total = int(self.jitter_counts.sum())
        if total == 0:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self.jitter_counts), q / 100.0 * total))
        return min((k + 1) * JITTER_BIN_S, self.jitter_max_s) * 1e3

    def summary(self) -> dict:
        return {
            "cycles": self.cycles,
            "busy_reads": self.busy_reads,
            "overruns": self.overruns,
            "jitter_ms": {
                "p50": self.jitter_percentile_ms(50),
                "p99": self.jitter_percentile_ms(99),
                "max": self.jitter_max_s * 1e3,
            },
            "arrived": self.arrived,
            "refused": self.refused,
            "stale_events": self.stale_events,
        }


class RobotSim:
    """The controller's side: step() is one cycle (no waiting); run() keeps the cycle."""

    def __init__(
        self,
        reader: LinkReader,
        robot: Robot,
        cycle_s: float = 0.004,
        joint_speed_deg_s: float = JOINT_SPEED_DEG_S,
        stale_s: float = 1.0,
        seed: int = 0,
        on_event: Callable[[dict], None] | None = None,
    ) -> None:
        if cycle_s <= 0:
            raise ValueError(f"the cycle must be positive, got {cycle_s} s")
        self.reader, self.robot, self.cycle_s = reader, robot, cycle_s
        self.speed = np.radians(joint_speed_deg_s)
        self.stale_s = stale_s
        self.rng = np.random.default_rng(seed)
        self.on_event = on_event or (lambda event: None)
        self.report = SimReport()
        self.q = robot.home_rad.copy()
        self._seen_update = 0
        self._queue: list[tuple[int, Slot]] = []
        # update, slot, arrival time, start time (monotonic s)
        self._moving: tuple[int, Slot, float, float] | None = None
        self._stale = False
        self._last: Snapshot | None = None

    def step(self, now_s: float) -> None:
        """One cycle at time now_s (monotonic s): read, then go on with the motion."""
        rep = self.report
        rep.cycles += 1
        snap = self.reader.read()
        if snap is None:
            rep.busy_reads += 1
        else:
            self._last = snap
            if snap.update != self._seen_update:
                self._seen_update = snap.update
                # A new unit replaces whatever was left of the last one's targets.
                self._queue = [(snap.update, s) for s in sorted(snap.slots, key=lambda s: s.index)]
        if self._last is not None:
            stale = heartbeat_age_s(self._last, now_s) > self.stale_s
            if stale != self._stale:
                self._stale = stale
                rep.stale_events += stale
                self.on_event({"event": "writer stale" if stale else "writer back"})
        if self._moving is not None and now_s >= self._moving[2]:
            self._arrive(*self._moving, now_s)
            self._moving = None
        if self._moving is None and self._queue:
            self._start(*self._queue.pop(0), now_s)

    def _start(self, update: int, slot: Slot, now_s: float) -> None:
        q, why = self._joints(slot)
        if why:
            event = {"event": "refused", "update": update, "target": slot.target, "reason": why}
            self.report.refused += 1
            self.on_event(event)
            return
        move_s = float(np.max(np.abs(q - self.q)) / self.speed)
        self.q = q
        self._moving = (update, slot, now_s + move_s, now_s)

    def _joints(self, slot: Slot) -> tuple[np.ndarray, str]:
        """The arm's own IK of the sent pose, seeded with the sent joints, and "" -- or
        why it will not go there: the pose out of its reach or joint limits, or its
        solution not the joints sent (a corrupt or mixed slot)."""
        ik = self.robot.ik(slot.T_base_robot, slot.joints_rad)
        if not ik.reachable:
            return self.q, f"the arm cannot take the pose: {ik.reason}"
        if np.max(np.abs(ik.joints_rad - slot.joints_rad)) > 1e-3:
            return self.q, "the sent joints are not the arm's solution for the sent pose"
        return ik.joints_rad, ""

    def _arrive(self, update: int, slot: Slot, _done: float, started_s: float, now_s) -> None:
        reached = reached_flange(slot.T_base_robot, self.robot.repeatability_mm, self.rng)
        error = float(np.linalg.norm(reached[:3, 3] - slot.T_base_robot[:3, 3]))
        arrival = Arrival(
            update, slot.product, slot.target, self.report.cycles, now_s - started_s, error, reached
        )
        self.report.arrivals.append(arrival)
        self.report.arrived += 1
        self.on_event(arrival.to_json())

    def run(
        self,
        duration_s: float | None = None,
        cycles: int | None = None,
        stop: Callable[[], bool] | None = None,
    ) -> SimReport:
        """Cycle on absolute deadlines until duration_s, cycles or stop() (whichever
        comes first; one of them is needed). A cycle that starts a whole period late is
        an overrun: the deadlines skip ahead instead of bunching up."""
        if duration_s is None and cycles is None and stop is None:
            raise ValueError("give a duration, a number of cycles or a stop test")
        start = time.monotonic()
        deadline = start
        n = 0
        while (
            (cycles is None or n < cycles)
            and (duration_s is None or deadline - start < duration_s)
            and (stop is None or not stop())
        ):
            now = time.monotonic()
            if deadline > now:
                time.sleep(deadline - now)
                now = time.monotonic()
            late = now - deadline
            self.report.late(late)
            self.step(now)
            n += 1
            deadline += self.cycle_s
            if late > self.cycle_s:
                skipped = int(late // self.cycle_s)
                self.report.overruns += skipped
                deadline += skipped * self.cycle_s
        return self.report
