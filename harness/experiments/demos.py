"""Expert demonstrations on the training objects for BC: the sim engineer's `harness.demos`, one
object per worker process (each object's demos depend only on the object and the seed)."""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from agent.primitives import PrimitiveConfig
from harness.demos import write_expert_demos

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class DemoReport:
    object_id: str
    kept: int
    paths: tuple[Path, ...]


def quiet_worker() -> None:
    """Initializer of worker processes: progress comes back through the parent, not INFO logs."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")


def _one(job: tuple[str, Path, int, int, PrimitiveConfig | None]) -> DemoReport:
    object_id, out_dir, count, seed, primitives = job
    paths = write_expert_demos(out_dir, objects=(object_id,), per_object=count, seed=seed, config=primitives)
    return DemoReport(object_id=object_id, kept=len(paths), paths=tuple(paths))


def generate_demos(
    objects: Sequence[str],
    out_dir: Path,
    *,
    count: int,
    seed: int,
    primitives: PrimitiveConfig | None = None,
    workers: int = 1,
    on_object: Callable[[DemoReport], None] | None = None,
) -> list[DemoReport]:
    """`count` successful expert demos per object (the same files `owmm demos --sim` writes for this
    seed), `workers` processes at a time."""
    jobs = [(oid, out_dir, count, seed, primitives) for oid in objects]
    reports: list[DemoReport] = []
    if workers > 1:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            workers, mp_context=context, initializer=quiet_worker, max_tasks_per_child=1
        ) as pool:
            for report in pool.map(_one, jobs):
                reports.append(report)
                if on_object is not None:
                    on_object(report)
        return reports
    for job in jobs:
        reports.append(_one(job))
        if on_object is not None:
            on_object(reports[-1])
    return reports
