"""Writes matfuse_lab/notes/eval.json for a newly shipped model: the figures of one
`python -m matfuse_lab eval --model M --out NEW.json --real ../shared/fixtures/real-materials` run on both sets
(held-out procedural and real), beside the figures of the model it replaces (the current top-level
ones, moved under `previous_model`), and for each model whether issue 19's targets are met.

    python matfuse_lab/notes/compose_eval.py NEW.json "previous (step N, git REV: what changed)"
    python matfuse_lab/notes/compose_eval.py                  # recomputes the targets of the current file
"""

import json
import sys
from pathlib import Path

EVAL = Path(__file__).parent / "eval.json"
HELD_OUT = "26-family generator, seeds >= 1,000,000"
MAPS = ("diffuse", "normal", "roughness", "specular")
CONSTANT_MAP_FLOOR = 0.02  # the issue counts a constant map's flat-colour floor as at least this


def targets(held_out: dict, real: dict) -> list[dict]:
    """Each of issue 19's targets as {target, figure, bound, met}: figure <= bound (< if strict, >= if at_least)."""
    rows = []

    def check(target, figure, bound, strict=False, at_least=False):
        met = figure >= bound if at_least else figure < bound if strict else figure <= bound
        rows.append({"target": target, "figure": round(figure, 4), "bound": round(bound, 4), "met": met})

    for name in MAPS:
        vq = real["vq"][name]
        floor = max(vq["mean_colour"], CONSTANT_MAP_FLOOR)
        check(f"real {name} VQ below its flat-colour floor", vq["vq"], floor, strict=True)
        check(f"real {name} VQ <= half its flat-colour floor", vq["vq"], floor / 2)
    check("real specular VQ <= 0.03", real["vq"]["specular"]["vq"], 0.03)
    for name in MAPS:
        vq = held_out["vq"][name]
        check(f"held-out {name} VQ <= half its flat-colour floor", vq["vq"], vq["mean_colour"] / 2)
        check(f"held-out {name} VQ below its 2 px blur", vq["vq"], vq["blur_2px"], strict=True)
    gen = held_out["generation"]
    check("held-out palette dE <= 15", gen["palette_delta_e"], 15.0)
    check("held-out palette dE <= half unconditional", gen["palette_delta_e"], gen["palette_delta_e_unconditional"] / 2)
    check("held-out sketch edge F1 >= 2x unconditional", gen["sketch_edge_f1"], 2 * gen["sketch_edge_f1_unconditional"],
          at_least=True)
    check("held-out text family accuracy >= 70 % over 26 families", gen["text_family_accuracy"], 0.7, at_least=True)
    return rows


def with_count(entry: dict) -> None:
    entry["targets"] = targets(entry["held_out"], entry["real"])
    met = sum(row["met"] for row in entry["targets"])
    entry["targets_met"] = f"{met} of {len(entry['targets'])}"


def main(new_file: str | None = None, previous_name: str | None = None) -> None:
    current = json.loads(EVAL.read_text())
    if new_file is not None:
        new = json.loads(Path(new_file).read_text())
        held_out = {"set": HELD_OUT, "vq": new["vq"], "generation": new["generation"]}
        previous = {key: current[key] for key in ("held_out", "real")}
        current = {"model": "default", "held_out": held_out, "real": new["real"],
                   "previous_model": {"model": previous_name, **previous}}
    with_count(current)
    with_count(current["previous_model"])
    EVAL.write_text(json.dumps(current, indent=2) + "\n")
    print(f"wrote {EVAL}: targets met {current['targets_met']} (previous model {current['previous_model']['targets_met']})")
    for row, before in zip(current["targets"], current["previous_model"]["targets"]):
        print(f"  {'met   ' if row['met'] else 'missed'} {row['target']}: {row['figure']} (bound {row['bound']}; "
              f"previous {before['figure']}, {'met' if before['met'] else 'missed'})")


if __name__ == "__main__":
    main(*sys.argv[1:])
