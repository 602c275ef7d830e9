"""A self-checking traffic pattern for the exchange area (inference.robot_link).

Every field of update u follows from u: 1 + u % 5 slots, slot k for product
"p{u % 7}", target "t{k}-{u}", index k, the flange at (u, u + k, -u) mm, every joint
u / 1000 + k rad. A copy that mixes two updates breaks the pattern, so a reader can
count torn copies without knowing what the writer meant to send. The suite's stress
test and benchmarks/link_stress.py both run it.
"""

from __future__ import annotations

import numpy as np

from inference.robot_link import CHECKED, REACHABLE, LinkWriter, Slot, Snapshot


def pattern_slots(update: int, n: int | None = None) -> list[Slot]:
    """The slots of ``update`` (n of them; the pattern's 1 + update % 5 by default)."""
    out = []
    for k in range(1 + update % 5 if n is None else n):
        T = np.eye(4)
        T[:3, 3] = [update, update + k, -update]
        joints = np.full(6, update * 1e-3 + k)
        out.append(Slot(f"p{update % 7}", f"t{k}-{update}", T, joints, REACHABLE | CHECKED, k))
    return out


def follows_pattern(snap: Snapshot) -> bool:
    """True when the copy is one whole update of the pattern (update 0: no slots)."""
    u = snap.update
    if u == 0:
        return len(snap.slots) == 0
    if len(snap.slots) != 1 + u % 5:
        return False
    for k, s in enumerate(snap.slots):
        if s.product != f"p{u % 7}" or s.target != f"t{k}-{u}" or s.index != k:
            return False
        if not np.array_equal(s.T_base_robot[:3, 3], [u, u + k, -u]):
            return False
        if not np.all(s.joints_rad == u * 1e-3 + k):
            return False
    return True


def publish_back_to_back(name: str, ready, stop, beat_every: int = 0) -> None:
    """A writer process: makes the area ``name``, sets ``ready``, then publishes the
    pattern's updates as fast as it can (and beats every ``beat_every`` updates, if
    given) until ``stop`` is set."""
    with LinkWriter(name, slot_count=8) as w:
        ready.set()
        u = 0
        while not stop.is_set():
            u += 1
            w.publish(pattern_slots(u))
            if beat_every and u % beat_every == 0:
                w.beat()
