"""Batch reports: one record per scene (`SceneReport`), written atomically as JSON, checked before a
run may replace a file with one, and merged: the per-shard reports of one farm job as one, for the
job's last step.

    matfuse-usd batch-report merge shard-0.json shard-1.json ... --out report.json

One record per scene: a scene reported by several shards (a task that was re-queued after a
report was written) keeps its last record in the order given. The merged report is written
atomically; the exit status is 1 when any scene failed or any report is missing or unreadable,
so the step can gate a publish.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .errors import OutputError, printable
from .textures import replacing
from .usd.output import check_output_dir


@dataclass
class SceneReport:
    scene: str
    status: str  # OK, SKIP, ERR
    reason: str = ""
    requests: int = 0
    materials: int = 0
    generated: int = 0
    cached: int = 0
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # composition problems, unknown attributes
    seconds: float = 0.0
    outputs: list[str] = field(default_factory=list)

    def line(self) -> str:
        if self.status == "ERR":
            return f"ERR  {printable(self.scene)}: {' '.join(self.reason.split())[:300]}"
        detail = self.reason or f"{self.materials} materials, {self.generated} generated, {self.cached} cached"
        if self.warnings:  # their text is in the report (--report)
            detail += f", {len(self.warnings)} warning{'s' * (len(self.warnings) > 1)}"
        return f"{self.status:<4} {printable(self.scene)} ({detail}, {self.seconds:.1f} s)"


def is_report(path: Path) -> bool:
    """Whether `path` is a regular file holding a batch report (a JSON list of scene records)."""
    if path.is_symlink() or not path.is_file():
        return False
    try:
        with open(path, "rb") as f:
            records = json.loads(f.read(1 << 28))
    except (OSError, ValueError):
        return False
    return isinstance(records, list) and all(_is_record(r) for r in records)


def _is_record(record) -> bool:
    """A scene record as `batch --report` writes it: each known field of its type (a malformed report
    is then named as one, not a raw TypeError in the merge)."""
    if not (isinstance(record, dict) and isinstance(record.get("scene"), str)
            and record.get("status") in ("OK", "SKIP", "ERR")):
        return False
    kinds = {"reason": str, "requests": int, "materials": int, "generated": int, "cached": int,
             "seconds": (int, float), "errors": list, "warnings": list, "outputs": list}
    return all(isinstance(record[k], kind) and not isinstance(record[k], bool) for k, kind in kinds.items()
               if k in record) and all(isinstance(v, str) for k in ("errors", "warnings", "outputs")
                                       for v in record.get(k, []))


def check_report_path(path: Path) -> None:
    """Refuse, before any scene, a report that would replace anything but a previous report (a scene,
    a texture, the output's root layer, a folder) or that cannot be written."""
    if path.is_dir():
        raise OutputError(f"{printable(path)}: the report path is a folder; give a file name such as "
                          f"{printable(path / 'report.json')}", refused=True)
    if (path.exists() or path.is_symlink()) and not is_report(path):
        raise OutputError(f"{printable(path)}: exists and is not a batch report; the report would replace it: "
                          "give another file", refused=True)
    check_output_dir(path.absolute().parent)


def write_report(reports: list[SceneReport], path: str | Path) -> Path:
    """The scene records as JSON, written atomically (a scheduler never reads half a report)."""
    path = Path(path)
    with replacing(path) as tmp:
        tmp.write_text(json.dumps([asdict(r) for r in reports], indent=2) + "\n")
    return path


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
