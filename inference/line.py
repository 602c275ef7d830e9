"""The line as a demo (``mixline run-line``): guidance images in, the robot moving.

The simulated controller (inference.robot_sim) runs in its own process on its fixed
cycle, reading the exchange area. This process owns the area: a thread beats its
heartbeat, and for each unit the image is located, the targets that passed every
check are published in one update, and the controller's arrivals at them are waited
for (up to ``timeout_s``) before the next unit comes.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from inference.robot_link import LinkError, LinkReader, LinkWriter, slots_from_location

#: How often the writer beats, s.
BEAT_S = 0.05


@dataclass
class Unit:
    """One guidance image and what the line knows of it: a name, the product type (as
    the light screen tells it) or None to let the top plate tell it, the image's time
    (Unix s) and the belt's position then (its encoder's, mm; 0 for a belt that stops),
    both published with the targets."""

    name: str
    image: np.ndarray
    product: str | None = None
    time_s: float = field(default_factory=time.time)  # when the image was taken
    belt_mm: float = 0.0


def _controller(link: str, cell_path, cycle_s: float, events, stop, seed: int) -> None:
    """The controller process: RobotSim (the arm of the cell at cell_path) until stop,
    its events and summary to events."""
    from inference.robot_sim import RobotSim
    from mixline.cell import Cell

    robot = Cell.load(cell_path).robot if cell_path else Cell.load().robot
    with LinkReader(link) as reader:
        sim = RobotSim(reader, robot, cycle_s=cycle_s, seed=seed, on_event=events.put)
        events.put({"event": "ready"})
        start = time.monotonic()
        sim.run(stop=stop.is_set)
        events.put(
            {"event": "summary", **sim.report.summary(), "seconds": time.monotonic() - start}
        )


def rendered_units(n: int, seed: int) -> Iterator[Unit]:
    """n units rendered on the fly by data_synth (configs/synth.yaml), each with its true
    type as the light screen would measure it."""
    from data_synth.config import SynthSetup
    from data_synth.scene import Synthesizer

    synth = Synthesizer(SynthSetup(), seed)
    for i in range(n):
        sample = synth.sample(i)
        image, _ = synth.render(sample)
        product = sample.product.name if sample.product is not None else None
        yield Unit(f"rendered-{i:04d}", image, product)


def run_line(
    units: Iterable[Unit],
    locate: Callable[[Unit], dict],
    link: str,
    cycle_s: float = 0.004,
    timeout_s: float = 10.0,
    seed: int = 0,
    on_result: Callable[[dict], None] | None = None,
    cell_path=None,
) -> dict:
    """Every unit through the line (module docstring); on_result gets each unit's
    record. cell_path: the cell config whose arm the controller has (default: the
    bundled one; give the locator's). Returns the summary: units, located, published
    targets, arrivals, the controller's cycles and jitter. LinkError when the
    controller does not start or dies."""
    ctx = mp.get_context("spawn")
    events, stop = ctx.Queue(), ctx.Event()
    records = []
    with LinkWriter(link) as writer:
        lock = threading.Lock()
        beating = threading.Event()

        def beat() -> None:
            while not beating.wait(BEAT_S):
                with lock:
                    writer.beat()

        beater = threading.Thread(target=beat, daemon=True)
        beater.start()
        controller = ctx.Process(
            target=_controller, args=(link, cell_path, cycle_s, events, stop, seed), daemon=True
        )
        controller.start()
        summary: dict = {}
        try:
            _await_ready(events, controller)
            for unit in units:
                if not controller.is_alive():
                    raise LinkError(f"the controller died (exit code {controller.exitcode})")
                t0 = time.perf_counter()
                result = locate(unit)
                locate_ms = 1000 * (time.perf_counter() - t0)
                slots = slots_from_location(result)
                record = {
                    "image": unit.name,
                    "product": result.get("product"),
                    "located": result.get("located"),
                    "reason": result.get("reason"),
                    "locate_ms": round(locate_ms, 1),
                    "published": [s.target for s in slots],
                    "arrived": [],
                }
                if slots:
                    with lock:
                        update = writer.publish(
                            slots, timestamp_s=unit.time_s, belt_mm=unit.belt_mm
                        )
                    record["update"] = update
                    record["arrived"], record["refused"], record["arrival_s"] = _await_arrivals(
                        events, update, len(slots), timeout_s, controller
                    )
                records.append(record)
                if on_result:
                    on_result(record)
        finally:
            beating.set()
            beater.join()  # no beat may run while the area is closed
            stop.set()
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                try:
                    e = events.get(timeout=0.5)
                except queue.Empty:
                    if not controller.is_alive():
                        break  # no summary is coming
                    continue
                if e.get("event") == "summary":
                    summary = e
                    break
            controller.join(5)
            if controller.is_alive():
                controller.terminate()
    published = sum(len(r["published"]) for r in records)
    arrived = sum(len(r["arrived"]) for r in records)
    return {
        "units": len(records),
        "located": sum(bool(r["located"]) for r in records),
        "targets_published": published,
        "targets_arrived": arrived,
        "controller": {k: v for k, v in summary.items() if k != "event"},
    }


def _await_ready(events, controller, timeout_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            if events.get(timeout=0.2).get("event") == "ready":
                return
        except queue.Empty:
            if not controller.is_alive():
                raise LinkError(
                    f"the controller did not start (exit code {controller.exitcode})"
                ) from None
    raise LinkError(f"the controller was not ready within {timeout_s:g} s")


def _await_arrivals(
    events, update: int, n: int, timeout_s: float, controller
) -> tuple[list[str], list[dict], float]:
    """The targets of ``update`` the controller reached within timeout_s, those it
    refused (with its reason), and the time until the last of them; LinkError if the
    controller dies meanwhile."""
    arrived: list[str] = []
    refused: list[dict] = []
    t0 = time.monotonic()
    while len(arrived) + len(refused) < n and time.monotonic() - t0 < timeout_s:
        try:
            e = events.get(timeout=0.05)
        except queue.Empty:
            if not controller.is_alive():
                raise LinkError(f"the controller died (exit code {controller.exitcode})") from None
            continue
        if e.get("update") != update:
            continue
        if e.get("event") == "arrived":
            arrived.append(e["target"])
        elif e.get("event") == "refused":
            refused.append({"target": e["target"], "reason": e["reason"]})
    return arrived, refused, round(time.monotonic() - t0, 3)
