"""``m2td3 report``: tables (Markdown, CSV) and figures (PNG) from evaluated run folders."""

from __future__ import annotations

from pathlib import Path

from m2td3.reporting.figures import candidate_traces, learning_curves, omega_landscapes
from m2td3.reporting.tables import (
    adversarial_markdown,
    adversarial_rows,
    aggregate,
    csv_table,
    find_adversarial_runs,
    find_runs,
    markdown_table,
)
from m2td3.training.storage import write_bytes


def write_report(paths: list[Path], out_dir: Path) -> dict[str, object]:
    """Grid-evaluated runs give table.md/csv and the figures; force-setting runs with an
    adversarial estimate give table9.md/csv (the seed's Table 9 layout)."""
    records = find_runs(paths)
    out_dir = Path(out_dir)
    rows = aggregate(records)
    markdown = markdown_table(rows) if rows else ""
    figures = []
    if rows:
        write_bytes(out_dir / "table.md", markdown.encode())
        write_bytes(out_dir / "table.csv", csv_table(rows).encode())
        figures = [
            *learning_curves(records, out_dir),
            *omega_landscapes(records, out_dir),
            *candidate_traces(records, out_dir),
        ]
    adversarial = adversarial_rows(find_adversarial_runs(paths))
    if adversarial:
        write_bytes(out_dir / "table9.md", adversarial_markdown(adversarial).encode())
        write_bytes(out_dir / "table9.csv", csv_table(adversarial, ("reference", "worst")).encode())
    return {
        "rows": rows,
        "markdown": markdown,
        "figures": figures,
        "out_dir": out_dir,
        "adversarial_rows": adversarial,
    }
