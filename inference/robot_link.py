"""The exchange area between mixline and the robot controller, in shared memory.

Recognition is slow and irregular; the controller runs on a fixed cycle. They meet in
one block of ``multiprocessing.shared_memory``: one writer (``mixline run-line``,
inference.line) publishes each unit's gripper targets in one atomic update, and any
number of readers (a controller's cycle) take the latest consistent copy without ever
waiting. The
writer also beats a heartbeat, so a reader can tell a live writer with nothing new
from a dead one.

Consistency is a seqlock. The writer makes the sequence counter odd, changes the data,
and makes it even again. A reader notes the counter, copies the block, and reads the
counter again: the copy is whole only if both readings are the same even number;
otherwise it tries again, a bounded number of times, and reports "busy" for this
cycle rather than wait. Stores and loads keep their program order on x86-64 (TSO),
which the seqlock needs; on weakly ordered CPUs (ARM) it would need fences that Python
cannot issue, so the link refuses to start there. The counter itself must be stored
and loaded whole (``_seq_word``): struct writes an integer byte by byte, and a carry
would then show, for an instant, an even value the counter held updates before (a
reader that stalled that long would take a torn copy as whole).

Binary layout, little-endian, version 2 (offsets in bytes; version 2 added belt_mm):

Header, 128 bytes:

====== ======= ===================================================================
offset type    field
====== ======= ===================================================================
0      8 s     magic ``b"MIXLINK\\0"``
8      u32     version (2)
12     u32     slot_count: the capacity in targets
16     u32     slot_size (256)
20     u32     header_size (128)
24     u64     seq: the seqlock counter (odd while the writer changes what follows)
32     u64     heartbeat: the writer's beats so far
40     f64     heartbeat_s: CLOCK_MONOTONIC of the last beat (s; the same clock in
               every process of the machine)
48     u64     update: the units published so far (a new unit: a new number)
56     f64     timestamp_s: the published unit's image time (Unix time, s)
64     u32     count: the slots in use
68     4 x     reserved (0)
72     f64     belt_mm: the belt's position (its encoder's reading, mm) when the
               published unit's image was taken; 0 on a belt that stops. A
               controller following the belt carries each target along the belt's
               x by the belt's travel since (its encoder now minus belt_mm)
80     48 x    reserved (0)
====== ======= ===================================================================

Slot k at 128 + 256 k, 256 bytes:

====== ========= ==================================================================
offset type      field
====== ========= ==================================================================
0      32 s      product name (UTF-8, NUL padded)
32     32 s      target name
64     16 f64    T_base_robot: the flange pose, 4 x 4 row-major, mm
192    6 f64     joints_rad: the IK solution, rad
240    u32       flags: bit 0 REACHABLE, bit 1 CHECKED (passed every check of the
                 locate pipeline); a published slot has both
244    u32       index: the target's place in its product's visiting order
248    8 x       reserved (0)
====== ========= ==================================================================
"""

from __future__ import annotations

import ctypes
import platform
import struct
import time
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

#: The area's name when none is given (/dev/shm/mixline on Linux).
LINK_NAME = "mixline"
MAGIC = b"MIXLINK\x00"
VERSION = 2
HEADER_SIZE = 128
SLOT_SIZE = 256
NAME_BYTES = 32

REACHABLE = 1
CHECKED = 2

_HEADER = struct.Struct("<8sIIII")  # magic, version, slot_count, slot_size, header_size
# heartbeat, heartbeat_s, update, timestamp_s, count, belt_mm
_BODY = struct.Struct("<QdQdI4xd")
_SEQ_AT, _BODY_AT = 24, 32
_SLOT = struct.Struct("<32s32s16d6dII8x")
assert _SLOT.size == SLOT_SIZE and _BODY_AT + _BODY.size <= HEADER_SIZE

#: A reader's tries in one cycle before it reports "busy" (never waits).
READ_TRIES = 4


class LinkError(RuntimeError):
    """The exchange area cannot be made, opened or written; the message says why."""


@dataclass(frozen=True)
class Slot:
    """One published target: T_base_robot (4, 4) mm, joints_rad (6,), flags."""

    product: str
    target: str
    T_base_robot: np.ndarray
    joints_rad: np.ndarray
    flags: int
    index: int


@dataclass(frozen=True)
class Snapshot:
    """One consistent copy of the area: seq (even), heartbeat and its time, the update
    number, its image time and the belt's position then (mm), the published slots."""

    seq: int
    heartbeat: int
    heartbeat_s: float
    update: int
    timestamp_s: float
    slots: tuple[Slot, ...]
    belt_mm: float = 0.0


def _seq_word(buf: memoryview) -> ctypes.c_uint64:
    """The seqlock counter as one aligned 8-byte word of ``buf``: its value is read and
    written by single loads and stores (x86-64 little-endian, as _check_platform
    requires; drop it before closing the area, which it holds open)."""
    return ctypes.c_uint64.from_buffer(buf, _SEQ_AT)


def _check_platform() -> None:
    machine = platform.machine().lower()
    # 64-bit x86 only: on 32-bit x86 the 8-byte counter is stored in two halves.
    if machine not in ("x86_64", "amd64"):
        raise LinkError(
            f"the seqlock needs x86-64's store and load order and 8-byte stores; "
            f"this CPU is {machine!r}"
        )


def _name(text: str, what: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > NAME_BYTES:
        raise LinkError(f"{what} {text!r} is longer than {NAME_BYTES} bytes")
    return raw


def _text(raw: bytes) -> str:
    return raw.rstrip(b"\x00").decode("utf-8", errors="replace")


class LinkWriter:
    """The one writer of the area ``name`` (made here, removed by close())."""

    def __init__(self, name: str, slot_count: int = 16) -> None:
        _check_platform()
        if not 1 <= slot_count <= 4096:
            raise LinkError(f"slot_count must be 1-4096, got {slot_count}")
        size = HEADER_SIZE + slot_count * SLOT_SIZE
        try:
            self._shm = shared_memory.SharedMemory(name=name, create=True, size=size)
        except FileExistsError:
            raise LinkError(
                f"shared memory {name!r} exists already: another writer runs, or one "
                "died without closing it (remove /dev/shm/" + name + ")"
            ) from None
        self.name, self.slot_count = name, slot_count
        self._buf = self._shm.buf
        self._buf[:size] = bytes(size)
        _HEADER.pack_into(self._buf, 0, MAGIC, VERSION, slot_count, SLOT_SIZE, HEADER_SIZE)
        self._seq = 0
        self._seq_at = _seq_word(self._buf)
        self._heartbeat = 0
        self._update = 0
        self._timestamp = 0.0
        self._belt_mm = 0.0
        self._count = 0
        self.beat()

    def _begin(self) -> None:
        self._seq = self._seq + 1 | 1  # odd: readers keep off
        self._seq_at.value = self._seq

    def _end(self) -> None:
        self._seq = self._seq + 1 & ~1  # even: the area is whole again
        self._seq_at.value = self._seq

    def _pack_body(self) -> None:
        _BODY.pack_into(
            self._buf,
            _BODY_AT,
            self._heartbeat,
            time.monotonic(),
            self._update,
            self._timestamp,
            self._count,
            self._belt_mm,
        )

    def beat(self) -> None:
        """Tell readers the writer is alive (call it every few cycles)."""
        self._begin()
        self._heartbeat += 1
        self._pack_body()
        self._end()

    def publish(
        self, slots: list[Slot], timestamp_s: float | None = None, belt_mm: float = 0.0
    ) -> int:
        """Replace the published targets by ``slots`` in one atomic update; returns
        its update number. timestamp_s: the unit's image time (default now); belt_mm:
        the belt's position then (the encoder's, mm; 0 for a belt that stops). Every
        slot must be REACHABLE and CHECKED: an unsure or unreachable target is never
        sent (LinkError)."""
        if len(slots) > self.slot_count:
            raise LinkError(f"{len(slots)} targets, the area holds {self.slot_count}")
        packed = []
        for s in slots:
            if s.flags & (REACHABLE | CHECKED) != REACHABLE | CHECKED:
                raise LinkError(f"target {s.target!r} is not reachable and checked: not sent")
            T = np.asarray(s.T_base_robot, float).reshape(16)
            q = np.asarray(s.joints_rad, float).reshape(6)
            if not (np.all(np.isfinite(T)) and np.all(np.isfinite(q))):
                raise LinkError(f"target {s.target!r} has a non-finite pose or joint")
            packed.append(
                _SLOT.pack(
                    _name(s.product, "product"),
                    _name(s.target, "target"),
                    *T,
                    *q,
                    s.flags,
                    s.index,
                )
            )
        stamp = time.time() if timestamp_s is None else float(timestamp_s)
        if not np.isfinite(stamp):
            raise LinkError(f"the timestamp must be finite, got {timestamp_s!r}")
        try:
            belt = float(belt_mm)
        except (TypeError, ValueError):
            belt = float("nan")
        if not np.isfinite(belt):
            raise LinkError(f"the belt position must be a finite mm value, got {belt_mm!r}")
        # Everything that can fail is done: from here the update cannot stop halfway.
        self._begin()
        try:
            for k, raw in enumerate(packed):
                at = HEADER_SIZE + k * SLOT_SIZE
                self._buf[at : at + SLOT_SIZE] = raw
            self._update += 1
            self._heartbeat += 1
            self._timestamp = stamp
            self._belt_mm = belt
            self._count = len(packed)
            self._pack_body()
        finally:
            self._end()
        return self._update

    def close(self) -> None:
        """Remove the area (readers still attached keep their mapping)."""
        if self._shm is not None:
            self._seq_at = self._buf = None
            self._shm.close()
            self._shm.unlink()
            self._shm = None

    def __enter__(self) -> LinkWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def slots_from_location(location: dict) -> list[Slot]:
    """The slots to publish for one ``mixline locate`` result (its JSON): none unless
    it is located; of its targets, the reachable ones, each CHECKED."""
    if not location.get("located"):
        return []
    out = []
    for k, t in enumerate(location.get("targets", [])):
        if not t.get("reachable") or t.get("joints_deg") is None:
            continue
        out.append(
            Slot(
                product=location["product"],
                target=t["name"],
                T_base_robot=np.asarray(t["T_base_robot"], float),
                joints_rad=np.radians(np.asarray(t["joints_deg"], float)),
                flags=REACHABLE | CHECKED,
                index=k,
            )
        )
    return out


class LinkReader:
    """A reader of the area ``name``: read() never waits."""

    def __init__(self, name: str) -> None:
        _check_platform()
        try:
            self._shm = _attach(name)
        except FileNotFoundError:
            raise LinkError(f"no shared memory {name!r}: is the writer running?") from None
        except ValueError:  # caught between the writer's create and its sizing
            raise LinkError(f"shared memory {name!r} is being made: try again") from None
        buf = self._shm.buf
        if len(buf) < HEADER_SIZE:
            self.close()
            raise LinkError(f"shared memory {name!r} is too small to be a mixline link")
        magic, version, slot_count, slot_size, header_size = _HEADER.unpack_from(buf, 0)
        if magic != MAGIC:
            self.close()
            raise LinkError(f"shared memory {name!r} is not a mixline link (magic {magic!r})")
        if version != VERSION or slot_size != SLOT_SIZE or header_size != HEADER_SIZE:
            self.close()
            raise LinkError(
                f"shared memory {name!r} has layout version {version} "
                f"({header_size}-byte header, {slot_size}-byte slots); this reader reads "
                f"version {VERSION}"
            )
        if len(buf) < HEADER_SIZE + slot_count * SLOT_SIZE:
            self.close()
            raise LinkError(f"shared memory {name!r} is smaller than its header says")
        self.name, self.slot_count = name, slot_count
        self._buf = buf
        self._seq_at = _seq_word(buf)
        self.retries = 0  # tries that found the writer busy, over the reader's life

    def read(self, tries: int = READ_TRIES) -> Snapshot | None:
        """The latest consistent copy, or None when the writer was busy on every try
        (take the previous one this cycle)."""
        buf, word = self._buf, self._seq_at
        for _ in range(tries):
            seq = word.value
            if seq & 1:
                self.retries += 1
                continue
            body = bytes(buf[_BODY_AT : _BODY_AT + _BODY.size])
            count = _BODY.unpack(body)[4]
            if count > self.slot_count:  # torn: the next check fails too
                self.retries += 1
                continue
            slots = bytes(buf[HEADER_SIZE : HEADER_SIZE + count * SLOT_SIZE])
            again = word.value
            if again != seq:
                self.retries += 1
                continue
            heartbeat, heartbeat_s, update, timestamp_s, count, belt_mm = _BODY.unpack(body)
            return Snapshot(
                seq,
                heartbeat,
                heartbeat_s,
                update,
                timestamp_s,
                _unpack_slots(slots, count),
                belt_mm,
            )
        return None

    def close(self) -> None:
        if self._shm is not None:
            self._seq_at = self._buf = None
            self._shm.close()
            self._shm = None

    def __enter__(self) -> LinkReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _unpack_slots(raw: bytes, count: int) -> tuple[Slot, ...]:
    out = []
    for k in range(count):
        f = _SLOT.unpack_from(raw, k * SLOT_SIZE)
        out.append(
            Slot(
                product=_text(f[0]),
                target=_text(f[1]),
                T_base_robot=np.array(f[2:18]).reshape(4, 4),
                joints_rad=np.array(f[18:24]),
                flags=f[24],
                index=f[25],
            )
        )
    return tuple(out)


def heartbeat_age_s(snapshot: Snapshot, now_s: float | None = None) -> float:
    """Seconds since the writer's last beat (CLOCK_MONOTONIC, any process)."""
    return (time.monotonic() if now_s is None else now_s) - snapshot.heartbeat_s


def _attach(name: str) -> shared_memory.SharedMemory:
    """Open an existing area without adopting it. Before Python 3.13 every opened
    segment is registered with the resource tracker, which removes it when the reader
    exits, under the writer's feet; unregistering afterwards would drop the writer's
    own registration where both live in one process. So registration is skipped while
    the segment is opened."""
    try:
        return shared_memory.SharedMemory(name=name, create=False, track=False)
    except TypeError:  # Python < 3.13: no track argument
        from multiprocessing import resource_tracker

        register = resource_tracker.register
        resource_tracker.register = lambda *args, **kwargs: None
        try:
            return shared_memory.SharedMemory(name=name, create=False)
        finally:
            resource_tracker.register = register
