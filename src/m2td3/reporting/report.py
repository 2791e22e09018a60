"""``m2td3 report``: tables (Markdown, CSV) and figures (PNG) from evaluated run folders."""

from __future__ import annotations

from pathlib import Path

from m2td3.reporting.figures import candidate_traces, learning_curves, omega_landscapes
from m2td3.reporting.tables import aggregate, csv_table, find_runs, markdown_table
from m2td3.training.storage import write_bytes


def write_report(paths: list[Path], out_dir: Path) -> dict[str, object]:
    records = find_runs(paths)
    rows = aggregate(records)
    out_dir = Path(out_dir)
    markdown = markdown_table(rows)
    write_bytes(out_dir / "table.md", markdown.encode())
    write_bytes(out_dir / "table.csv", csv_table(rows).encode())
    figures = [
        *learning_curves(records, out_dir),
        *omega_landscapes(records, out_dir),
        *candidate_traces(records, out_dir),
    ]
    return {"rows": rows, "markdown": markdown, "figures": figures, "out_dir": out_dir}
