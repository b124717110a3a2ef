"""Merge the benchmark fragments ``docs/bench/<area>.md`` into ``docs/benchmarks.md``.

Each benchmark script writes its own fragment (figures + the command that produced them);
this script puts the hand-written summary (``docs/bench/_summary.md``) first and then every
fragment in pipeline order, rewriting image links so they resolve from ``docs/``.

    python benchmarks/collect_docs.py
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from recogpose_core.io import write_bytes_atomic

ORDER = ("motion", "mocap_sources", "render", "library", "evaluation", "segmentation", "flow", "retrieval", "tracking",
         "additions", "scale", "ann_tracking", "speed")


def main() -> int:
    docs = Path(__file__).resolve().parent.parent / "docs"
    bench = docs / "bench"
    names = [n for n in ORDER if (bench / f"{n}.md").is_file()]
    names += sorted(p.stem for p in bench.glob("*.md") if p.stem not in ORDER and not p.stem.startswith("_"))
    parts = []
    summary = bench / "_summary.md"
    if summary.is_file():
        parts.append(summary.read_text().rstrip() + "\n")
    parts.append("## Contents\n\n" + "\n".join(f"- [{n}](#{n})" for n in names) + "\n")
    for n in names:
        text = (bench / f"{n}.md").read_text().rstrip() + "\n"
        # links relative to docs/bench/ -> relative to docs/
        text = re.sub(r"\]\((?!https?:|/|#)([^)]+)\)", lambda m: f"]({os.path.normpath('bench/' + m.group(1))})", text)
        text = re.sub(r"^#+ ", "### ", text, count=1, flags=re.M)  # fragment title one level down
        parts.append(f'<a id="{n}"></a>\n\n' + text)
    out = docs / "benchmarks.md"
    write_bytes_atomic(out, ("\n".join(parts)).encode("utf-8"))
    print(f"wrote {out} from {len(names)} fragments: {', '.join(names)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
