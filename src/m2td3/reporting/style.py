"""How the report's figures look and are printed: text sizes, the short label, colour and line of
each configuration, the words for the report's numbers, the file formats.

A leaf of ``reporting``: the figures (figures.py) and the statistics' interval plot
(robust_stats.py) both take their labels and colours from here, so a method has one colour and
one short label in every figure of a report, and the statistics never import the other figures'
plotting.
"""

from __future__ import annotations

import hashlib
import re
import textwrap
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from matplotlib.typing import RcKeyType

from m2td3.errors import M2TD3Error

#: Text sizes for a figure printed at its own size (7-8 pt, legible at 100 % in a paper),
#: TrueType fonts in PDFs (editable text; journals refuse Type 3 fonts).
PRINT_STYLE: dict[RcKeyType, Any] = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "figure.titlesize": 8,
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
    "svg.hashsalt": "m2td3",  # the SVG's element ids, random by default: the same bytes twice
}
#: The widest figure (inches): a two-column paper's text width.
MAX_WIDTH = 7.2
#: Raster resolution of the PNGs (PDF and SVG are vector).
DPI = 300
RETURN = "(return)"

#: R_worst's definition (the one meaning of "worst" in every table and figure of a report,
#: docs/evaluation.md) is in run_folder/statistics.py with the other statistics'; this is it,
#: short, for a figure's caption.
R_WORST_SHORT = (
    "R_worst, as in table.md: each seed's lowest R(μ, ω) over the grid, then the mean over seeds"
)

#: The formats ``m2td3 report --format`` writes.
FORMATS = ("png", "pdf", "svg")

#: Colour-blind-safe colours: Okabe & Ito's, yellow left out (it vanishes on white paper), the two
#: blues far apart in the order, then two of Tol's (wine, teal).
PALETTE = (
    "#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#000000", "#56B4E9", "#999999",
    "#882255", "#44AA99",
)  # fmt: skip
#: Markers that tell apart configurations sharing a colour (more than len(PALETTE) of them).
MARKERS = ("o", "s", "^", "D", "v", "P")
#: Our algorithms first, in this order: m2td3 takes the first colour in every report.
ORDER = (
    "m2td3", "soft-m2td3", "m2ddpg", "m3ddpg", "td3", "dr", "rarl-td3", "rarl-ddpg", "rarl-trpo",
)  # fmt: skip


def base_label(label: str) -> str:
    """The algorithm (or external policy) name that starts a configuration label."""
    return label.split(" [", 1)[0].split(" (", 1)[0].split(", ", 1)[0].strip() or label


def short_labels(labels: Iterable[str]) -> dict[str, str]:
    """A short legend label for each full configuration label: its algorithm's name, numbered
    (``m2td3 #1``, ``m2td3 #2``) when several configurations share it."""
    by_base: dict[str, list[str]] = defaultdict(list)
    for label in sorted(set(labels)):
        by_base[base_label(label)].append(label)
    short = {}
    for base, members in by_base.items():
        for i, label in enumerate(members, 1):
            short[label] = base if len(members) == 1 else f"{base} #{i}"
    return short


def label_key(short: dict[str, str]) -> list[str]:
    """``short = full configuration`` for every label that was shortened."""
    return [f"{s} = {full}" for full, s in sorted(short.items(), key=lambda i: i[1]) if s != full]


#: Characters of a legend entry or panel title per line before it wraps (7 pt: ~0.06 in each).
LEGEND_WRAP = 70


def wrapped(text: str, width: int = LEGEND_WRAP) -> str:
    """``text`` broken at spaces into lines of at most ``width`` characters (a long
    configuration label stays whole, never cut at the figure's edge)."""
    return textwrap.fill(text, width, break_long_words=False, break_on_hyphens=False)


@dataclass(frozen=True)
class LabelStyle:
    """How one configuration is drawn in every figure of a report."""

    short: str
    colour: str
    marker: str
    external: bool  # a policy evaluated with `evaluate --policy`: dashed lines
    label: str = ""  # the full configuration label (table.md's row), what legends show

    @property
    def linestyle(self) -> str:
        return "--" if self.external else "-"

    @property
    def legend(self) -> str:
        """The legend's text for this configuration: the full label (the key itself, not a
        short name to look up elsewhere), wrapped when long."""
        return wrapped(self.label or self.short)


def _hashed_slot(name: str, slots: int) -> int:
    return int(hashlib.sha256(name.encode()).hexdigest(), 16) % slots


def colour_of(label: str) -> str:
    """A configuration's colour, a function of its label alone, so it is the same in every
    report whatever else the report holds: each of our algorithms has its own (in
    :data:`ORDER`, m2td3 the first), any other algorithm or external policy the palette colour
    its name's SHA-256 picks. Configurations of one algorithm share its colour; their markers
    tell them apart (:func:`label_styles`)."""
    base = base_label(label)
    if base in ORDER:
        return PALETTE[ORDER.index(base)]
    return PALETTE[_hashed_slot(base, len(PALETTE))]


def label_styles(labels: Iterable[str], external: Iterable[str] = ()) -> dict[str, LabelStyle]:
    """One style per configuration label, the table every figure of a report draws with. A
    label's colour is :func:`colour_of` it, never its rank among the report's labels; the
    configurations sharing a colour (variants of one algorithm, or two names whose hashes
    meet) get distinct markers, in order of name. Ordered as legends list them: our algorithms
    first (in :data:`ORDER`), then the others (external policies included) by name."""
    labels = sorted(set(labels))
    external = set(external)
    short = short_labels(labels)

    def rank(label: str) -> tuple[int, str]:
        base = base_label(label)
        return (ORDER.index(base) if base in ORDER else len(ORDER), short[label])

    sharing: dict[str, int] = defaultdict(int)
    styles = {}
    for label in sorted(labels, key=rank):
        colour = colour_of(label)
        marker = MARKERS[sharing[colour] % len(MARKERS)]
        sharing[colour] += 1
        styles[label] = LabelStyle(short[label], colour, marker, label in external, label)
    return styles


def file_slug(text: str) -> str:
    """``text`` as part of a file name: letters, digits, ``.``, ``_``, ``+``, ``-`` kept, ``" #"``
    a ``-`` (``m2td3 #2`` -> ``m2td3-2``), anything else ``_`` and then 6 hex digits of its
    SHA-256, so two labels never share a file (``sb3|td3`` and ``sb3/td3``)."""
    plain = text.replace(" #", "-")
    slug = re.sub(r"[^\w.+-]", "_", plain, flags=re.ASCII)
    if slug != plain:
        slug += "-" + hashlib.sha256(text.encode()).hexdigest()[:6]
    return slug


def parse_formats(formats: str | Sequence[str]) -> tuple[str, ...]:
    """``"png,pdf"`` or ``["png", "pdf"]`` as the formats to write, each once, in the order
    given; an unknown one is one line naming those there are."""
    items = formats.split(",") if isinstance(formats, str) else list(formats)
    chosen: list[str] = []
    for item in items:
        name = str(item).strip().lower().removeprefix(".")
        if name not in FORMATS:
            raise M2TD3Error(
                f"--format takes {', '.join(FORMATS)} (comma-separated), got {str(item)!r}"
            )
        if name not in chosen:
            chosen.append(name)
    if not chosen:
        raise M2TD3Error(f"--format takes {', '.join(FORMATS)} (comma-separated), got none")
    return tuple(chosen)


#: Metadata left out of the files, so the same report gives the same bytes (no dates).
_NO_DATES = {"pdf": {"CreationDate": None}, "svg": {"Date": None}, "png": {}}


def save_figure(figure: Figure, path: Path, formats: Sequence[str] = ("png",)) -> list[Path]:
    """``figure`` as ``path`` plus each format's suffix (``x`` -> ``x.png``, ``x.pdf``; appended,
    since a run folder's name may hold a dot), each written to a hidden temporary file first and
    renamed, so a reader never sees half a figure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    with matplotlib.rc_context(PRINT_STYLE):  # ticks made while drawing take the print sizes
        for fmt in formats:
            target = path.with_name(f"{path.name}.{fmt}")
            tmp = target.with_name(f".{target.stem}.tmp.{fmt}")
            figure.savefig(tmp, format=fmt, dpi=DPI, metadata=_NO_DATES[fmt])
            tmp.replace(target)
            written.append(target)
    return written
