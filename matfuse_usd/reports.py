"""Batch reports merged: the per-shard JSON reports of one farm job as one, for the job's last step.

    matfuse-usd batch-report merge shard-0.json shard-1.json ... --out report.json

One record per scene: a scene reported by several shards (a task that was re-queued after a
report was written) keeps its last record in the order given. The merged report is written
atomically; the exit status is 1 when any scene failed or any report is missing or unreadable,
so the step can gate a publish.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from .batch import SceneReport, is_report, write_report
from .errors import printable


@dataclass
class MergedReport:
    scenes: list[SceneReport] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # reports that are missing or unreadable

    @property
    def failed(self) -> bool:
        return bool(self.problems) or any(s.status == "ERR" for s in self.scenes)

    def summary(self) -> str:
        counts = {s: sum(r.status == s for r in self.scenes) for s in ("OK", "SKIP", "ERR")}
        missing = f", {len(self.problems)} report(s) missing or unreadable" if self.problems else ""
        return (f"{len(self.scenes)} scenes: {counts['OK']} OK, {counts['SKIP']} skipped, "
                f"{counts['ERR']} failed{missing}")


def merge_reports(paths: list[str | os.PathLike]) -> MergedReport:
    merged, by_scene = MergedReport(), {}
    for path in map(Path, paths):
        if not is_report(path):
            why = "missing" if not path.exists() else "not a batch report"
            merged.problems.append(f"{printable(path)}: {why} (did its shard run to the end?)")
            continue
        for record in json.loads(path.read_text()):
            known = {k: v for k, v in record.items() if k in SceneReport.__dataclass_fields__}
            by_scene[record["scene"]] = SceneReport(**known)
    merged.scenes = sorted(by_scene.values(), key=lambda r: r.scene)
    return merged


def write_merged(merged: MergedReport, out: str | os.PathLike) -> Path:
    """The merged records, as `batch --report` writes them, to `out`."""
    return write_report(merged.scenes, out)


__all__ = ["MergedReport", "merge_reports", "write_merged"]
