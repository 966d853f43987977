"""The content blocks of a report (headings, paragraphs, tables, figures, preformatted text) and the formatting
of values in them; the templates of :mod:`triaxds.report.render` turn the blocks into HTML or Markdown.

A value that cannot be a result is never shown as one: a standard error larger than its value is shown as
"not determined", a void ratio <= 0 as "impossible".
"""

from __future__ import annotations

import base64
import io
import math
import re
from collections.abc import Iterable, Sequence

import numpy as np

#: largest number of rows shown open; longer tables are folded into <details>
OPEN_ROWS = 12
#: resolution of the report's figures [dots per inch]
FIG_DPI = 110


# ---------------------------------------------------------------------------------------------
# formatting
# ---------------------------------------------------------------------------------------------
def is_missing(x) -> bool:
    """True for None and for a non-finite float."""
    try:
        return x is None or (isinstance(x, (float, np.floating)) and not math.isfinite(float(x)))
    except (TypeError, ValueError):
        return False


def fmt(x, digits: int = 4) -> str:
    """A number or value as text: 4 significant digits, '—' for missing, yes/no for booleans."""
    if isinstance(x, np.ndarray) and x.ndim == 0:
        x = x.item()
    if isinstance(x, np.generic):
        x = x.item()
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            return "—" if math.isnan(x) else ("∞" if x > 0 else "−∞")
        return f"{x:.{digits}g}"
    if isinstance(x, bytes):
        return x.decode("utf-8", "replace")
    return str(x)


def fmt_list(values, digits: int = 4, limit: int = 10) -> str:
    """Sorted unique values as 'a, b, c' (numbers formatted, long lists shortened)."""
    vals = [v.item() if isinstance(v, np.generic) else v for v in values]
    vals = [v for v in vals if not is_missing(v)]
    try:
        uniq = sorted(set(vals))
    except TypeError:
        uniq = list(dict.fromkeys(vals))
    text = [fmt(v, digits) for v in uniq]
    if len(text) > limit:
        text = text[: limit - 2] + ["…", text[-1]] + [f"({len(uniq)} values)"]
    return ", ".join(text) if text else "—"


def fmt_range(values) -> str:
    """'min – max' of the finite values (or one value, or '—')."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return "—"
    lo, hi = float(a.min()), float(a.max())
    return fmt(lo) if math.isclose(lo, hi, rel_tol=1e-9) else f"{fmt(lo)} – {fmt(hi)}"


def slug(text: str) -> str:
    """An HTML anchor from any text."""
    s = re.sub(r"[^A-Za-z0-9]+", "-", str(text)).strip("-").lower()
    return s[:40] or "x"


def as_bool(x) -> bool:
    """A flag read back from an archive (bool, 0/1, 'true', b'yes' ...) as a bool."""
    if isinstance(x, (bytes, np.bytes_)):
        x = x.decode()
    if isinstance(x, str):
        return x.strip().lower() in ("true", "1", "yes")
    try:
        return bool(x) and not (isinstance(x, float) and math.isnan(x))
    except (TypeError, ValueError):
        return False


def attr_text(v) -> str:
    """An attribute value as text (lists joined with commas)."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return ", ".join(fmt(x) for x in v)
    return fmt(v)


# ---------------------------------------------------------------------------------------------
# blocks
# ---------------------------------------------------------------------------------------------
class Cell:
    """A table cell: text plus an optional CSS class (``ok``, ``bad``, ``num``, ``warn``)."""

    __slots__ = ("cls", "text")

    def __init__(self, text, cls: str = ""):
        self.text = text
        self.cls = cls


def cell(x) -> Cell:
    """A table cell of any value (numbers right-aligned, flags coloured)."""
    if isinstance(x, Cell):
        return x
    if isinstance(x, (bool, np.bool_)):
        return Cell("yes" if x else "no", "ok" if x else "bad")
    if isinstance(x, (int, float, np.integer, np.floating)):
        return Cell(fmt(x), "num")
    return Cell(fmt(x))


def value_cell(v, se=None, *, fixed: bool = False, positive: bool = False) -> Cell:
    """A fitted value with its standard error, honestly.

    ``v ± se`` when the error is smaller than the value; "not determined" (with the numbers, in red) when
    the error is larger than the value, since the data then do not fix it; ``(fixed)`` for a parameter held
    fixed; "impossible" for ``positive`` quantities (void ratios) that are <= 0.
    """
    if is_missing(v):
        return Cell("—", "num")
    v = float(v)
    if positive and v <= 0:
        return Cell(f"impossible ({fmt(v)} ≤ 0)", "num bad")
    if fixed:
        return Cell(f"{fmt(v)} (fixed)", "num")
    if se is None:
        return Cell(fmt(v), "num")
    if is_missing(se):
        return Cell(f"{fmt(v)} ± —", "num")
    se = float(se)
    if abs(se) > abs(v):
        return Cell(f"not determined ({fmt(v)} ± {fmt(se, 2)})", "num bad")
    return Cell(f"{fmt(v)} ± {fmt(se, 2)}", "num" + (" warn" if abs(se) > 0.5 * abs(v) else ""))


def table(
    columns: Sequence[str],
    rows: Iterable[Sequence],
    caption: str = "",
    *,
    collapsed: bool | None = None,
    note: str = "",
) -> dict:
    """A table block; folded into <details> when it has more than OPEN_ROWS rows (or when asked)."""
    rows = [[cell(c) for c in r] for r in rows]
    if collapsed is None:
        collapsed = len(rows) > OPEN_ROWS
    return dict(
        type="table",
        columns=[str(c) for c in columns],
        rows=rows,
        caption=caption,
        collapsed=collapsed,
        note=note,
        nrows=len(rows),
    )


def para(text: str, cls: str = "") -> dict:
    """A paragraph block (``cls``: ``absent``, ``warn`` or ``note``)."""
    return dict(type="para", text=text, cls=cls)


def pre(text: str, caption: str = "", collapsed: bool = True) -> dict:
    """A preformatted-text block (lmfit reports, history)."""
    return dict(type="pre", text=str(text), caption=caption, collapsed=collapsed)


def heading(text: str, anchor: str = "") -> dict:
    """A sub-heading block."""
    return dict(type="heading", text=text, anchor=anchor)


# ---------------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------------
class Figures:
    """Draws the report's figures with :mod:`triaxds.figures` and keeps them as PNG blocks.

    A figure function that raises gives an error block naming the figure, the function and the error (and a
    record in :attr:`failures`), never a substitute figure.
    """

    def __init__(self, dpi: int = FIG_DPI):
        self.dpi = dpi
        self.items: list[dict] = []
        self.failures: list[dict] = []

    def draw(self, kind: str, material: str, caption: str, fn, /, *args, **kwargs) -> dict:
        """Call ``fn(*args, **kwargs)`` (a :mod:`triaxds.figures` function) and add the figure it returns."""
        name = f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"
        try:
            fig = fn(*args, **kwargs)
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=self.dpi, facecolor="white")
        except Exception as exc:  # noqa: BLE001 - any failure of a figure is reported in the report, by name
            block: dict = dict(
                type="figure_error",
                caption=caption,
                function=name,
                error=f"{type(exc).__name__}: {exc}".splitlines()[0],
            )
            self.failures.append(block)
            return block
        data = buf.getvalue()
        fname = f"fig{len(self.items) + 1:02d}-{slug(kind)}-{slug(material)}.png"
        block = dict(
            type="figure",
            caption=caption,
            alt=f"{kind} of {material}".strip(),
            function=name,
            png=data,
            b64=base64.b64encode(data).decode("ascii"),
            filename=fname,
            src=fname,
        )
        self.items.append(block)
        return block


__all__ = [
    "FIG_DPI",
    "OPEN_ROWS",
    "Cell",
    "Figures",
    "as_bool",
    "attr_text",
    "cell",
    "fmt",
    "fmt_list",
    "fmt_range",
    "heading",
    "is_missing",
    "para",
    "pre",
    "slug",
    "table",
    "value_cell",
]
