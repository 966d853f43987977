"""Rendering a report's sections with jinja2: one self-contained HTML file, or Markdown with its figures as PNG
files beside it.

Every string that comes from the data (material names, file names, attributes) is escaped: HTML through
jinja2's autoescaping, Markdown through an escaping ``finalize`` hook that covers every ``{{ }}``
(:func:`md_escape`).  Output is streamed to a temporary file and renamed (an existing report survives a failed
write); the Markdown figure folder is written beside it first and swapped in whole.
"""

from __future__ import annotations

import html
import os
import re
import shutil
import urllib.parse
from importlib import resources
from pathlib import Path

import jinja2
from markupsafe import Markup

from ..exceptions import ArchiveError
from ..io.atomic import atomic_path, make_temp_dir

_MD_SPECIAL = re.compile(r"([\\`*_\[\]{}|#~$!])")


def md_escape(text) -> str:
    """Escape a string for Markdown: HTML metacharacters as entities, Markdown ones with a backslash.

    ``< > &`` become ``&lt; &gt; &amp;`` (Markdown renderers pass raw HTML through), and
    ``\\ ` * _ [ ] { } | # ~ $ !`` get a backslash so that no emphasis, link, table cell break,
    heading or math span can start inside a data string.  Newlines become spaces (table rows are one line).
    """
    s = str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    s = _MD_SPECIAL.sub(r"\\\1", s)
    return re.sub(r"[\r\n]+", " ", s)


def _template_source(name: str) -> str:
    return (resources.files("triaxds.report") / "templates" / name).read_text(encoding="utf-8")


def environment(fmt_: str):
    """The jinja2 environment of a format (``"html"``: autoescape; ``"md"``: escaping finalize)."""
    loader = jinja2.FunctionLoader(_template_source)
    if fmt_ == "html":
        return jinja2.Environment(
            loader=loader,
            autoescape=jinja2.select_autoescape(
                enabled_extensions=("html", "htm", "xml", "j2"), default_for_string=True, default=True
            ),
            trim_blocks=True,
            lstrip_blocks=True,
            undefined=jinja2.StrictUndefined,
        )

    def finalize(value):  # every {{ }} of the Markdown template is escaped unless marked safe
        if isinstance(value, Markup):
            return str(value)
        return md_escape("" if value is None else value)

    env = jinja2.Environment(
        loader=loader,
        autoescape=False,
        finalize=finalize,
        trim_blocks=True,
        lstrip_blocks=True,
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
    )
    env.filters["h"] = lambda v: Markup(html.escape(str(v), quote=True))
    env.filters["url"] = lambda v: Markup(urllib.parse.quote(str(v), safe="/#"))
    return env


def _stream(template, out: Path, ctx: dict) -> None:
    with atomic_path(out) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            for piece in template.generate(**ctx):
                fh.write(piece)


def write_html(out: Path, ctx: dict) -> Path:
    """Render the HTML report (figures embedded as base64 PNG) to ``out``."""
    _stream(environment("html").get_template("report.html"), out, dict(ctx, embed=True))
    return out


#: the list of the files triaxds wrote into a Markdown report's ``<stem>_files/`` folder
MANIFEST = ".triaxds-report"


def _check_own_folder(files_dir: Path) -> None:
    """An existing ``<stem>_files/`` is replaced only when it holds nothing but what triaxds wrote there
    (its :data:`MANIFEST` lists it); anything else is the user's, and the report is refused, naming it."""
    if not files_dir.exists():
        return
    if not files_dir.is_dir():
        raise ArchiveError(f"{files_dir}: exists and is not a folder; the report's figures go there: choose another -o")
    manifest = files_dir / MANIFEST
    own = set(manifest.read_text(encoding="utf-8").split("\n")) | {MANIFEST} if manifest.is_file() else set()
    foreign = sorted(p.name for p in files_dir.iterdir() if p.name not in own or not p.is_file())
    if foreign:
        raise ArchiveError(
            f"{files_dir}: holds files triaxds did not write ({', '.join(foreign[:5])}"
            f"{' ...' if len(foreign) > 5 else ''}); move them, or write the report under another name"
        )


def write_markdown(out: Path, ctx: dict, figures: list[dict]) -> Path:
    """Render the Markdown report to ``out`` and its figures to ``<stem>_files/`` beside it (a folder of the
    user's is never removed: :func:`_check_own_folder`)."""
    files_dir = out.with_name(f"{out.stem}_files")
    _check_own_folder(files_dir)
    for block in figures:
        block["src"] = f"{files_dir.name}/{block['filename']}"
    tmp_dir = make_temp_dir(files_dir)  # the umask applies (mkdtemp gives 0700)
    try:
        for block in figures:
            (tmp_dir / block["filename"]).write_bytes(block["png"])
        if figures:
            (tmp_dir / MANIFEST).write_text("\n".join(block["filename"] for block in figures), encoding="utf-8")
        if files_dir.exists():
            shutil.rmtree(files_dir)
        if figures:
            os.replace(tmp_dir, files_dir)
        else:
            tmp_dir.rmdir()
        _stream(environment("md").get_template("report.md"), out, dict(ctx, embed=False))
    finally:
        if tmp_dir.exists():
            shutil.rmtree(tmp_dir, ignore_errors=True)
    return out


__all__ = [
    "MANIFEST",
    "environment",
    "md_escape",
    "write_html",
    "write_markdown",
]
