"""The shared-memory exchange area: layout, atomic updates, staleness, bad use."""

from __future__ import annotations

import multiprocessing as mp
import os
import struct
import time

import numpy as np
import pytest

from inference import robot_link as rl
from inference.link_selftest import follows_pattern, pattern_slots, publish_back_to_back
from inference.robot_link import CHECKED, REACHABLE, LinkError, LinkReader, LinkWriter, Slot


@pytest.fixture
def name():
    return f"mixline-test-{os.getpid()}-{time.monotonic_ns()}"


def test_the_layout_is_the_documented_one(name):
    with LinkWriter(name, slot_count=4) as w:
        w.publish(pattern_slots(3, 2), timestamp_s=1234.5, belt_mm=-52.25)
        raw = bytes(w._shm.buf[: rl.HEADER_SIZE + 4 * rl.SLOT_SIZE])
    assert raw[:8] == b"MIXLINK\x00"
    assert struct.unpack_from("<IIII", raw, 8) == (2, 4, 256, 128)
    seq, heartbeat = struct.unpack_from("<QQ", raw, 24)
    assert seq % 2 == 0 and seq == 4 and heartbeat == 2  # two updates: the first beat, one publish
    assert struct.unpack_from("<Q", raw, 48)[0] == 1  # update
    assert struct.unpack_from("<d", raw, 56)[0] == 1234.5  # timestamp
    assert struct.unpack_from("<I", raw, 64)[0] == 2  # count
    assert struct.unpack_from("<d", raw, 72)[0] == -52.25  # belt_mm
    assert raw[68:72] == bytes(4) and raw[80:128] == bytes(48)  # reserved
    slot1 = 128 + 256
    assert raw[slot1 : slot1 + 32].rstrip(b"\x00") == b"p3"
    assert raw[slot1 + 32 : slot1 + 64].rstrip(b"\x00") == b"t1-3"
    T = np.array(struct.unpack_from("<16d", raw, slot1 + 64)).reshape(4, 4)
    assert T[:3, 3].tolist() == [3.0, 4.0, -3.0] and T[3].tolist() == [0, 0, 0, 1]
    assert struct.unpack_from("<6d", raw, slot1 + 192) == (1.003,) * 6
    assert struct.unpack_from("<II", raw, slot1 + 240) == (REACHABLE | CHECKED, 1)


def test_a_reader_sees_each_update_whole_and_the_heartbeat(name):
    with LinkWriter(name, slot_count=8) as w, LinkReader(name) as r:
        first = r.read()
        assert first.update == 0 and first.slots == () and first.heartbeat == 1
        assert first.belt_mm == 0.0
        w.publish(pattern_slots(7, 3), timestamp_s=99.0, belt_mm=1250.5)
        snap = r.read()
        assert snap.update == 1 and snap.timestamp_s == 99.0 and len(snap.slots) == 3
        assert snap.belt_mm == 1250.5
        assert snap.slots[2].target == "t2-7" and snap.slots[2].T_base_robot[1, 3] == 9.0
        w.beat()
        later = r.read()
        assert later.heartbeat == snap.heartbeat + 1 and later.update == 1
        assert rl.heartbeat_age_s(later) < 1.0
        assert rl.heartbeat_age_s(later, later.heartbeat_s + 5.0) == 5.0


def test_a_reader_never_waits_on_a_writer_caught_mid_update(name):
    """A writer that died between its two counter steps leaves the counter odd: the
    reader gives up after its tries instead of spinning."""
    with LinkWriter(name) as w, LinkReader(name) as r:
        w._begin()
        t0 = time.perf_counter()
        assert r.read() is None
        assert time.perf_counter() - t0 < 0.01 and r.retries == rl.READ_TRIES
        w._end()
        assert r.read() is not None


def test_only_reachable_checked_targets_are_sent(name):
    with LinkWriter(name, slot_count=2) as w:
        bad = pattern_slots(1, 1)[0]
        with pytest.raises(LinkError, match="not reachable and checked"):
            w.publish([Slot(bad.product, bad.target, bad.T_base_robot, bad.joints_rad,
                            REACHABLE, 0)])  # fmt: skip
        with pytest.raises(LinkError, match="holds 2"):
            w.publish(pattern_slots(4, 3))
        with pytest.raises(LinkError, match="longer than 32 bytes"):
            w.publish([Slot("x" * 33, "t", np.eye(4), np.zeros(6), REACHABLE | CHECKED, 0)])
        with pytest.raises(LinkError, match="non-finite"):
            w.publish([Slot("p", "t", np.full((4, 4), np.nan), np.zeros(6),
                            REACHABLE | CHECKED, 0)])  # fmt: skip
        with LinkReader(name) as r:
            assert r.read().update == 0  # nothing half-published


def test_slots_come_only_from_a_located_result_and_its_reachable_targets():
    T = np.eye(4).tolist()
    loc = {
        "located": True,
        "product": "compact-700",
        "targets": [
            {"name": "label", "T_base_robot": T, "joints_deg": [0, 90, 0, 0, 0, 0],
             "reachable": True},
            {"name": "nut", "T_base_robot": T, "joints_deg": None, "reachable": False},
        ],
    }  # fmt: skip
    slots = rl.slots_from_location(loc)
    assert [s.target for s in slots] == ["label"] and slots[0].joints_rad[1] == np.pi / 2
    assert slots[0].flags == REACHABLE | CHECKED
    assert rl.slots_from_location(loc | {"located": False}) == []


@pytest.mark.parametrize("machine", ["i686", "aarch64"])
def test_a_cpu_without_x86_64s_whole_8_byte_stores_is_refused(machine, monkeypatch):
    monkeypatch.setattr(rl.platform, "machine", lambda: machine)
    with pytest.raises(LinkError, match=f"this CPU is '{machine}'"):
        rl._check_platform()
    monkeypatch.setattr(rl.platform, "machine", lambda: "x86_64")
    rl._check_platform()


def test_opening_what_is_not_a_link_is_refused(name):
    with pytest.raises(LinkError, match="is the writer running"):
        LinkReader(name)
    from multiprocessing import shared_memory

    other = shared_memory.SharedMemory(name=name, create=True, size=256)
    try:
        with pytest.raises(LinkError, match="not a mixline link"):
            LinkReader(name)
        with pytest.raises(LinkError, match="exists already"):
            LinkWriter(name)
    finally:
        other.close()
        other.unlink()


def test_no_torn_read_over_100000_cycles_with_the_writer_in_another_process(name):
    ctx = mp.get_context("fork")
    ready, stop = ctx.Event(), ctx.Event()
    writer = ctx.Process(target=publish_back_to_back, args=(name, ready, stop, 50), daemon=True)
    writer.start()
    try:
        assert ready.wait(10)
        with LinkReader(name) as r:
            torn = busy = 0
            updates = set()
            for _ in range(100_000):
                snap = r.read()
                if snap is None:
                    busy += 1
                    continue
                torn += not follows_pattern(snap)
                updates.add(snap.update)
        print(f"100000 reads: {len(updates)} updates seen, {busy} busy, {r.retries} retries")
        assert torn == 0
        assert len(updates) > 100  # the writer really was writing meanwhile
    finally:
        stop.set()
        writer.join(10)
    assert writer.exitcode == 0


def _reachable_slots(robot, n=3):
    out = []
    for k in range(n):
        q = robot.home_rad + np.radians([10.0 * (k + 1), -5.0, 5.0, 0.0, 10.0, 0.0])
        T = robot.fk(q)
        out.append(Slot("p", f"t{k}", T, robot.ik(T, robot.home_rad).joints_rad,
                        REACHABLE | CHECKED, k))  # fmt: skip
    return out


def _reachable_targets(robot) -> list[dict]:
    """Two reachable targets as the locate JSON gives them (the slots' poses and joints)."""
    return [
        {"name": s.target, "T_base_robot": s.T_base_robot.tolist(),
         "joints_deg": np.degrees(s.joints_rad).tolist(), "reachable": True}
        for s in _reachable_slots(robot, n=2)
    ]  # fmt: skip


def test_the_simulated_controller_visits_each_new_target_in_order(name):
    from inference.robot_sim import RobotSim
    from mixline.cell import Cell

    robot = Cell.load().robot
    events = []
    with LinkWriter(name) as w, LinkReader(name) as r:
        sim = RobotSim(r, robot, cycle_s=0.004, joint_speed_deg_s=100.0, stale_s=10.0,
                       on_event=events.append)  # fmt: skip
        w.publish(_reachable_slots(robot))
        t0 = time.monotonic()
        for i in range(100):  # 0.4 s of cycles on a simulated clock
            sim.step(t0 + i * 0.004)
        w.publish(_reachable_slots(robot)[:1])  # the next unit
        for i in range(100, 200):
            sim.step(t0 + i * 0.004)
    # Each move turns its largest joint by 10 deg: 0.1 s at 100 deg/s, 25 cycles.
    arrived = [e for e in events if e["event"] == "arrived"]
    assert [(e["update"], e["target"]) for e in arrived] == [(1, "t0"), (1, "t1"), (1, "t2"),
                                                            (2, "t0")]  # fmt: skip
    assert all(abs(e["move_s"] - 0.1) <= 0.0041 for e in arrived[:3]), arrived
    assert all(e["error_mm"] < 10 * robot.repeatability_mm for e in arrived)
    assert sim.report.refused == 0 and sim.report.busy_reads == 0


def test_the_controller_refuses_what_its_arm_cannot_take_and_notices_a_stale_writer(name):
    from inference.robot_sim import RobotSim
    from mixline.cell import Cell

    robot = Cell.load().robot
    events = []
    with LinkWriter(name) as w, LinkReader(name) as r:
        sim = RobotSim(r, robot, stale_s=0.5, on_event=events.append)
        far = np.eye(4)
        far[:3, 3] = [5000.0, 0.0, 0.0]  # beyond the arm's reach
        w.publish([Slot("p", "far", far, np.zeros(6), REACHABLE | CHECKED, 0)])
        now = time.monotonic()
        sim.step(now)
        assert events[0]["event"] == "refused" and "cannot take the pose" in events[0]["reason"]
        near = _reachable_slots(robot, n=1)[0]
        wrong = Slot("p", "mixed", near.T_base_robot, near.joints_rad + 0.1, REACHABLE | CHECKED, 0)
        w.publish([wrong])  # joints that are not the arm's solution for the pose
        sim.step(now)
        assert events[1]["event"] == "refused" and "not the arm's solution" in events[1]["reason"]
        sim.step(now + 0.6)  # no beat for 0.6 s
        assert events[-1] == {"event": "writer stale"} and sim.report.stale_events == 1
        w.beat()
        sim.step(time.monotonic())
        assert events[-1] == {"event": "writer back"}


def test_the_line_publishes_located_units_and_the_controller_reaches_their_targets(name):
    from inference.line import Unit, run_line
    from mixline.cell import Cell

    robot = Cell.load().robot

    def locate(unit):
        if unit.name == "empty":
            return {"located": False, "reason": "no unit", "product": None, "targets": []}
        targets = _reachable_targets(robot)
        targets.append({"name": "far", "T_base_robot": np.eye(4).tolist(), "joints_deg": None,
                        "reachable": False})  # fmt: skip
        return {"located": True, "reason": "", "product": "p", "targets": targets}

    units = [Unit("a", np.zeros((4, 4))), Unit("empty", np.zeros((4, 4))), Unit("b", None)]
    records = []
    summary = run_line(units, locate, name, cycle_s=0.002, timeout_s=20, on_result=records.append)
    assert [r["published"] for r in records] == [["t0", "t1"], [], ["t0", "t1"]]
    assert [r["arrived"] for r in records] == [["t0", "t1"], [], ["t0", "t1"]]
    assert summary["units"] == 3 and summary["located"] == 2
    assert summary["targets_published"] == 4 and summary["targets_arrived"] == 4
    assert summary["controller"]["cycles"] > 0 and summary["controller"]["refused"] == 0


def test_the_line_stops_with_an_error_when_the_controller_dies_on_its_last_unit(name):
    import multiprocessing
    import signal

    from inference.line import Unit, run_line
    from mixline.cell import Cell

    robot = Cell.load().robot

    def locate(unit):  # the controller is killed while the unit is being located
        for child in multiprocessing.active_children():
            os.kill(child.pid, signal.SIGKILL)
            child.join(5)
        targets = _reachable_targets(robot)
        return {"located": True, "reason": "", "product": "p", "targets": targets}

    t0 = time.monotonic()
    with pytest.raises(LinkError, match=r"the controller died \(exit code -9\)"):
        run_line([Unit("last", None)], locate, name, cycle_s=0.002, timeout_s=20)
    assert time.monotonic() - t0 < 15  # not the arrivals' 20 s


def test_a_publish_that_fails_leaves_the_area_whole_and_readable(name):
    with LinkWriter(name) as w, LinkReader(name) as r:
        w.publish(pattern_slots(1))
        with pytest.raises((LinkError, ValueError)):
            w.publish(pattern_slots(2, 2), timestamp_s="soon")
        with pytest.raises(LinkError, match="belt position"):
            w.publish(pattern_slots(2, 2), belt_mm=float("nan"))
        snap = r.read()
        assert snap is not None and snap.update == 1 and follows_pattern(snap)
        w.publish(pattern_slots(2))
        assert r.read().update == 2 and r.read().seq % 2 == 0
