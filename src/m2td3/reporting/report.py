"""``m2td3 report``: tables (Markdown, CSV) and figures (PNG) from evaluated run folders."""

from __future__ import annotations

from pathlib import Path

from m2td3.errors import M2TD3Error
from m2td3.reporting.figures import (
    candidate_traces,
    learning_curves,
    omega_curves,
    omega_landscapes,
)
from m2td3.reporting.tables import (
    adversarial_markdown,
    adversarial_rows,
    aggregate,
    csv_table,
    find_adversarial_runs,
    find_runs,
    markdown_table,
)
from m2td3.run_folder import ReportFolder, exclusive, write_bytes


def write_report(paths: list[Path], out_dir: Path) -> dict[str, object]:
    """Grid-evaluated runs give table.md/csv and the figures; force-setting runs with an
    adversarial estimate give table9.md/csv (the seed's Table 9 layout). Runs that could not
    be reported are listed under the table with the reason."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise M2TD3Error(f"--out {out_dir} is a file; give a folder for the report")
    records, left_out = find_runs(paths)
    with exclusive(ReportFolder(out_dir).lock_file, "report folder"):
        return _write(paths, out_dir, records, left_out)


def _write(paths, out_dir: Path, records, left_out) -> dict[str, object]:
    report = ReportFolder(out_dir)
    rows = aggregate(records)
    markdown = markdown_table(rows) if rows else ""
    if left_out:
        markdown += "\nLeft out:\n\n" + "".join(
            f"- {item.run_dir}: {item.reason}\n" for item in left_out
        )
    figures = []
    if rows:
        write_bytes(report.table_md, markdown.encode())
        write_bytes(report.table_csv, csv_table(rows).encode())
        figures = [
            *learning_curves(records, out_dir),
            *omega_landscapes(records, out_dir),
            *candidate_traces(records, out_dir),
            *omega_curves(records, out_dir),
        ]
    adversarial = adversarial_rows(find_adversarial_runs(paths)[0])
    if adversarial:
        write_bytes(report.table9_md, adversarial_markdown(adversarial).encode())
        write_bytes(report.table9_csv, csv_table(adversarial, ("reference", "worst")).encode())
    return {
        "rows": rows,
        "markdown": markdown,
        "figures": figures,
        "out_dir": out_dir,
        "adversarial_rows": adversarial,
        "left_out": left_out,
    }
