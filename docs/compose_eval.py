"""Writes docs/eval.json and docs/eval_real.json for a newly shipped model: the figures of one
`matfuse-usd eval --model M --out NEW.json --real ../shared/fixtures/real-materials` run, beside the
figures of the model it replaces (the docs' current top-level figures, under `previous_model`).

    python docs/compose_eval.py NEW.json "previous (step N, git REV: what changed)"
"""

import json
import sys
from pathlib import Path

DOCS = Path(__file__).parent
HELD_OUT = "26-family generator, seeds >= 1,000,000"


def main(new_file: str, previous_name: str) -> None:
    new = json.loads(Path(new_file).read_text())
    held_out = json.loads((DOCS / "eval.json").read_text())
    real = json.loads((DOCS / "eval_real.json").read_text())
    previous = {"model": previous_name, "vq": held_out["vq"], "generation": held_out["generation"]}
    write(DOCS / "eval.json", {"model": "default", "vq": new["vq"], "generation": new["generation"],
                               "previous_model": previous, "held_out": HELD_OUT})
    write(DOCS / "eval_real.json", {"model": "default", "real": new["real"],
                                    "previous_model": {"model": previous_name, "real": real["real"]}})


def write(path: Path, report: dict) -> None:
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main(*sys.argv[1:])
