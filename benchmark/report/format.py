"""How numbers, names and tables are written in every report file (Markdown, HTML, CSV)."""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import pandas as pd

MISSING = "—"


def is_num(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


def _absent(x: Any) -> bool:
    return not is_num(x) or math.isnan(float(x))


def fmt_sig(x: Any) -> str:
    """3 significant figures (at most 3 decimals); NaN → "—"."""
    if _absent(x):
        return MISSING
    if math.isinf(float(x)):
        return "∞"
    v = float(x)
    a = abs(v)
    dec = 0 if a >= 100 else 1 if a >= 10 else 2 if a >= 1 else 3
    s = f"{v:.{dec}f}"
    return "0" if float(s) == 0 and v == 0 else s


def fmt_mm(x_m: Any) -> str:
    """Metres → millimetres with 3 significant figures (at most 3 decimals); NaN → "—"."""
    return fmt_sig(float(x_m) * 1e3) if is_num(x_m) else MISSING


def fmt_int(x: Any) -> str:
    """A count; NaN → "—"."""
    return MISSING if _absent(x) else str(int(x))


def fmt_pct(x: Any) -> str:
    """A fraction as a percentage with one decimal; NaN → "—"."""
    return MISSING if _absent(x) else f"{100 * float(x):.1f} %"


def fmt_num(x: Any, dec: int = 2) -> str:
    """``dec`` decimals; NaN → "—", ±inf → "∞"."""
    if _absent(x):
        return MISSING
    if math.isinf(float(x)):
        return "∞"
    return f"{float(x):.{dec}f}"


def sort_key(x: Any) -> str:
    """A number as the page's ``data-sort`` attribute: exact, "" when missing, ±1e309 for ±inf
    (what JavaScript's ``Number()`` reads as ±Infinity)."""
    if _absent(x):
        return ""
    return repr(float(x)) if not math.isinf(float(x)) else ("1e309" if x > 0 else "-1e309")


def short_hash(h: str) -> str:
    """``sha256:<64 hex>`` → ``sha256:<first 12>``; "—" stays."""
    if h == MISSING:
        return h
    algo, _, digest = h.rpartition(":")
    return (f"{algo}:" if algo else "") + digest[:12]


def md_table(header: Sequence[str], rows: Iterable[Sequence[str]], align: str | None = None) -> str:
    """A Markdown table; ``align`` one letter per column, ``l`` or ``r`` (default: the first
    column left, the others right)."""
    def esc(s: Any) -> str:
        return str(s).replace("|", "\\|").replace("\n", " ")

    align = align or ("l" + "r" * (len(header) - 1))
    sep = ["---:" if a == "r" else ":---" for a in align]
    lines = ["| " + " | ".join(esc(h) for h in header) + " |", "| " + " | ".join(sep) + " |"]
    lines += ["| " + " | ".join(esc(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def csv_text(df: pd.DataFrame) -> str:
    """A report's CSV: no index, 10 significant digits, ``\\n`` line ends."""
    return df.to_csv(index=False, float_format="%.10g", lineterminator="\n")
