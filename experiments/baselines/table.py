"""The Commander quality table: every method of ``experiments.baselines.run`` on each target
set, every measure of ``ddhrl.core.quality``, and each rel-L2 as a multiple of the floor's.

    python -m experiments.baselines.table RESULTS.json... --out TABLE.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

MEASURES = (("rel_l2", "rel-L2", "{:.3f}"), ("rel_l2_blur", "blurred rel-L2", "{:.3f}"),
            ("chamfer_px", "chamfer (px)", "{:.3f}"))


def table(results: list[dict]) -> str:
    """Markdown: one block of rows per results file (a target set), methods as run."""
    lines = ["| targets | method | " + " | ".join(name for _, name, _ in MEASURES)
             + " | rel-L2 / floor | ms a sketch |",
             "|---|---|" + "---:|" * (len(MEASURES) + 2)]
    for result in results:
        rows = result["rows"]
        floor = next((r["rel_l2"] for r in rows if r["method"] == "floor"), None)
        name = Path(result["targets"].split(":")[0]).stem + (
            f":{result['targets'].split(':')[1]}" if ":" in result["targets"] else "")
        for r in rows:
            ratio = f"{r['rel_l2'] / floor:.2f}" if floor else "-"
            cells = [fmt.format(r[key]) if key in r else "-" for key, _, fmt in MEASURES]
            lines.append(f"| {name} ({r['targets']}) | {r['method']} | " + " | ".join(cells)
                         + f" | {ratio} | {r['ms_per_sketch']:.1f} |")
    devices = sorted({f"{r['device']}, {r['cpu_cores']} cores, commit {r['commit']}"
                      for r in results})
    commands = [r.get("command", "") for r in results]
    return "\n".join([*lines, "", "Measured on " + "; ".join(devices) + ".", "",
                      *(f"    {c}" for c in commands if c), ""])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", type=Path, help="experiments.baselines.run --out files")
    ap.add_argument("--out", type=Path, required=True, help="the Markdown table to write")
    args = ap.parse_args(argv)
    try:
        results = [json.loads(path.read_text()) for path in args.results]
    except (OSError, json.JSONDecodeError) as error:
        print(f"baselines.table: {error}", file=sys.stderr)
        return 2
    args.out.write_text(table(results))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
