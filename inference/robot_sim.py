"""A simulated robot controller on the exchange area (inference.robot_link).

It runs a fixed cycle: every ``cycle_s`` it reads the area (never waiting), and when a
new update appears it takes that unit's targets in their visiting order. For each it
checks the sent joints: within its limits, and putting the flange at the sent pose by
its own forward kinematics (a slot that fails is refused, not moved to). It "moves"
there in the time its slowest joint needs at ``joint_speed_deg_s``, and reports the
arrival with the flange pose reached: the target off by the arm's repeatability. A
writer whose heartbeat is older than ``stale_s`` is reported stale (once, and again
when it comes back). The cycle is kept by absolute deadlines, whatever the writer does;
how late each cycle starts (its jitter) is measured.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from inference.robot_link import LinkReader, Slot, Snapshot, heartbeat_age_s
from mixline import se3
from mixline.robot import Robot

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


@dataclass
class SimReport:
    """What a run did: cycles, busy reads, jitter (s: each cycle's start after its
    deadline), arrivals, refusals and stale episodes."""

    cycles: int = 0
    busy_reads: int = 0
    overruns: int = 0
    jitter_s: list[float] = field(default_factory=list)
    arrivals: list[Arrival] = field(default_factory=list)
    refused: list[dict] = field(default_factory=list)
    stale_events: int = 0

    def summary(self) -> dict:
        j = np.array(self.jitter_s) * 1e3 if self.jitter_s else np.zeros(1)
        return {
            "cycles": self.cycles,
            "busy_reads": self.busy_reads,
            "overruns": self.overruns,
            "jitter_ms": {
                "p50": float(np.percentile(j, 50)),
                "p99": float(np.percentile(j, 99)),
                "max": float(j.max()),
            },
            "arrived": len(self.arrivals),
            "refused": len(self.refused),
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
        self._moving: tuple[int, Slot, float, int] | None = None  # update, slot, done at, cycles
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
            self._arrive(*self._moving)
            self._moving = None
        if self._moving is None and self._queue:
            self._start(*self._queue.pop(0), now_s)

    def _start(self, update: int, slot: Slot, now_s: float) -> None:
        why = self._refusal(slot)
        if why:
            event = {"event": "refused", "update": update, "target": slot.target, "reason": why}
            self.report.refused.append(event)
            self.on_event(event)
            return
        move_s = float(np.max(np.abs(slot.joints_rad - self.q)) / self.speed)
        self.q = slot.joints_rad.copy()
        self._moving = (update, slot, now_s + move_s, self.report.cycles)

    def _refusal(self, slot: Slot) -> str:
        """Why the arm will not take the slot ("" if it will): its joints outside the
        limits, or not putting the flange at the sent pose (a corrupt or mixed slot)."""
        if not self.robot.within_limits(slot.joints_rad):
            return "the sent joints are beyond the joint limits"
        d_mm, a_rad = se3.pose_difference(self.robot.fk(slot.joints_rad), slot.T_base_robot)
        if d_mm > 0.01 or a_rad > 1e-5:
            return f"the sent joints put the flange {d_mm:.2f} mm from the sent pose"
        return ""

    def _arrive(self, update: int, slot: Slot, _done: float, started: int) -> None:
        rep_mm = self.robot.repeatability_mm
        reached = slot.T_base_robot.copy()
        reached[:3, 3] += self.rng.normal(0.0, rep_mm, 3)
        error = float(np.linalg.norm(reached[:3, 3] - slot.T_base_robot[:3, 3]))
        arrival = Arrival(
            update,
            slot.product,
            slot.target,
            self.report.cycles,
            (self.report.cycles - started) * self.cycle_s,
            error,
            reached,
        )
        self.report.arrivals.append(arrival)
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
            self.report.jitter_s.append(late)
            self.step(now)
            n += 1
            deadline += self.cycle_s
            if late > self.cycle_s:
                skipped = int(late // self.cycle_s)
                self.report.overruns += skipped
                deadline += skipped * self.cycle_s
        return self.report
