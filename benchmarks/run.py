"""`make bench`: run every ``benchmarks/bench_*.py`` and print one table of figures.

Each module exposes ``run() -> list[dict]`` with keys ``area``, ``metric``, ``value``, ``unit``
and optionally ``target`` and ``note``. Timings are medians over repeats; ratios compare with a
baseline measured in the same run, because the machines are shared and noisy.
Set ``ATMO_BENCH=name1,name2`` to run only some modules (for example ``ATMO_BENCH=vehicle``).
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _modules() -> list[Path]:
    wanted = {w.strip() for w in os.environ.get("ATMO_BENCH", "").split(",") if w.strip()}
    paths = sorted(HERE.glob("bench_*.py"))
    return [p for p in paths if not wanted or p.stem.removeprefix("bench_") in wanted]


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def _format(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1e5 else f"{value:,.0f}"
    return str(value)


def main() -> int:
    rows: list[dict] = []
    failures = 0
    for path in _modules():
        started = time.perf_counter()
        print(f"[bench] {path.stem} ...", file=sys.stderr, flush=True)
        try:
            rows.extend(_load(path).run())
        except Exception:
            failures += 1
            traceback.print_exc()
            rows.append({"area": path.stem, "metric": "FAILED", "value": "see traceback",
                         "unit": ""})
        print(f"[bench] {path.stem} done in {time.perf_counter() - started:.1f} s",
              file=sys.stderr, flush=True)
    headers = ["area", "metric", "value", "unit", "target", "note"]
    table = [[_format(row.get(h, "")) for h in headers] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in table)) if table else len(h)
              for i, h in enumerate(headers)]
    print(" | ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)))
    print("-|-".join("-" * w for w in widths))
    for row in table:
        print(" | ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)))
    out = HERE / "results.json"
    out.write_text(json.dumps(rows, indent=2, default=str))
    print(f"\nwritten {out}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
