"""A self-contained HTML report: sections of prose, tables and figures, one file, no network.

Every figure is embedded as a ``data:image/png;base64`` URI and the stylesheet is inline, so
``report.html`` can be mailed, archived or opened offline and shows exactly what was computed.

Every number a table shows can carry the JSON pointer of the value it was formatted from
(``data-json="/steps/shapers/commands/band/duration_s"``) and the value itself
(``data-value``), so a test — or a sceptical reader — can check the report against
``results.json`` cell by cell.
"""

from __future__ import annotations

import base64
import html
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

from shapegen._version import __version__
from shapegen.fileio import write_text_atomic

_CSS = """
body { font-family: -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; margin: 2em auto;
       max-width: 72em; padding: 0 1.5em; color: #1d2126; line-height: 1.45; }
h1 { font-size: 1.6em; border-bottom: 2px solid #2b6cb0; padding-bottom: .3em; }
h2 { font-size: 1.25em; margin-top: 2em; color: #2b6cb0; }
table { border-collapse: collapse; margin: .8em 0 1.2em; font-size: .92em; }
th, td { border: 1px solid #cbd2d9; padding: .25em .6em; }
th { background: #edf2f7; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; font-family: "DejaVu Sans Mono", monospace; }
caption { caption-side: top; text-align: left; font-weight: 600; padding-bottom: .3em; }
figure { margin: 1em 0 1.6em; }
figure img { max-width: 100%; border: 1px solid #e2e8f0; }
figcaption { font-size: .9em; color: #4a5568; }
.note { border-left: 4px solid #d69e2e; background: #fffbea; padding: .5em .9em; margin: 1em 0; }
.unavailable { border-left: 4px solid #c53030; background: #fff5f5; padding: .5em .9em; margin: 1em 0; }
.ok { color: #276749; font-weight: 600; } .bad { color: #c53030; font-weight: 600; }
footer { margin-top: 3em; font-size: .85em; color: #718096; }
nav ol { columns: 2; }
"""


@dataclass(frozen=True)
class Num:
    """A number in a table: value, format, and the JSON pointer it comes from (if any)."""

    value: float | int | None
    fmt: str = ".4g"
    pointer: str | None = None

    def text(self) -> str:
        return format_number(self.value, self.fmt)


def format_number(value: Any, fmt: str = ".4g") -> str:
    """How the report prints a number: ``fmt`` for finite values, an em dash for missing."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"  # missing or not a number (results.json stores it as null)
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)) and not (isinstance(value, float) and not math.isfinite(value)):
        return format(value, fmt)
    return html.escape(str(value))


def _cell(v: Any) -> str:
    if isinstance(v, Num):
        attrs = f' data-fmt="{html.escape(v.fmt)}"'
        if v.pointer is not None:
            attrs += f' data-json="{html.escape(v.pointer)}"'
            attrs += f' data-value="{html.escape(repr(v.value))}"'
        return f'<td class="num"{attrs}>{v.text()}</td>'
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return f'<td class="num">{format_number(v)}</td>'
    return f"<td>{html.escape(format_number(v) if v is None or isinstance(v, bool) else str(v))}</td>"


@dataclass
class Section:
    title: str
    anchor: str
    parts: list[str] = field(default_factory=list)

    def paragraph(self, text: str) -> "Section":
        self.parts.append(f"<p>{html.escape(text)}</p>")
        return self

    def html_paragraph(self, markup: str) -> "Section":
        """A paragraph of trusted markup (built by this package, never from user text)."""
        self.parts.append(f"<p>{markup}</p>")
        return self

    def note(self, text: str) -> "Section":
        self.parts.append(f'<div class="note">{html.escape(text)}</div>')
        return self

    def unavailable(self, what: str, reason: str) -> "Section":
        """Say plainly that a step could not run — never show numbers that were not computed."""
        self.parts.append(f'<div class="unavailable"><strong>{html.escape(what)} is unavailable:</strong> '
                          f"{html.escape(reason)}</div>")
        return self

    def table(self, columns: Sequence[str], rows: Iterable[Sequence[Any]], caption: str | None = None,
              table_id: str | None = None) -> "Section":
        head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
        body = "\n".join("<tr>" + "".join(_cell(v) for v in row) + "</tr>" for row in rows)
        cap = f"<caption>{html.escape(caption)}</caption>" if caption else ""
        tid = f' id="{html.escape(table_id)}"' if table_id else ""
        self.parts.append(f"<table{tid}>{cap}<thead><tr>{head}</tr></thead><tbody>\n{body}\n</tbody></table>")
        return self

    def figure(self, png: str | Path | bytes, caption: str, alt: str | None = None) -> "Section":
        """Embed a PNG (a path or its bytes) as a data URI."""
        data = png if isinstance(png, bytes) else Path(png).read_bytes()
        if not data.startswith(b"\x89PNG\r\n\x1a\n"):
            raise ValueError(f"figure {caption!r}: not a PNG")
        uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
        name = "" if isinstance(png, bytes) else f' data-file="{html.escape(Path(png).name)}"'
        self.parts.append(f'<figure><img src="{uri}" alt="{html.escape(alt or caption)}"{name}>'
                          f"<figcaption>{html.escape(caption)}</figcaption></figure>")
        return self


class Report:
    """An HTML document built section by section (see module docstring)."""

    def __init__(self, title: str, subtitle: str | None = None):
        self.title = title
        self.subtitle = subtitle
        self.sections: list[Section] = []

    def section(self, title: str) -> Section:
        s = Section(title, f"s{len(self.sections) + 1}")
        self.sections.append(s)
        return s

    def insert_section(self, index: int, title: str) -> Section:
        """A section placed before others already built (e.g. a summary written last)."""
        s = Section(title, f"s{len(self.sections) + 1}")
        self.sections.insert(index, s)
        return s

    def bullets(self, section: Section, items) -> Section:
        section.parts.append("<ul>" + "".join(f"<li>{html.escape(str(i))}</li>" for i in items) + "</ul>")
        return section

    @property
    def figure_count(self) -> int:
        return sum(p.startswith("<figure>") for s in self.sections for p in s.parts)

    def render(self) -> str:
        toc = "".join(f'<li><a href="#{s.anchor}">{html.escape(s.title)}</a></li>' for s in self.sections)
        body = "\n".join(f'<section id="{s.anchor}"><h2>{html.escape(s.title)}</h2>\n' + "\n".join(s.parts)
                         + "</section>" for s in self.sections)
        sub = f"<p>{html.escape(self.subtitle)}</p>" if self.subtitle else ""
        # A few lines of script mark each figure once the browser has decoded it, so a headless
        # browser's DOM dump tells whether every figure really displays (the test checks it).
        script = ("<script>window.addEventListener('load', function () {"
                  "var imgs = document.images, ok = 0; for (var i = 0; i < imgs.length; i++) {"
                  "var good = imgs[i].complete && imgs[i].naturalWidth > 0;"
                  "imgs[i].setAttribute('data-decoded', good ? 'yes' : 'no'); if (good) ok++; }"
                  "document.body.setAttribute('data-figures-decoded', ok + '/' + imgs.length); });</script>")
        return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
                f'<meta name="viewport" content="width=device-width, initial-scale=1">'
                f"<title>{html.escape(self.title)}</title><style>{_CSS}</style></head>\n"
                f"<body><h1>{html.escape(self.title)}</h1>{sub}<nav><ol>{toc}</ol></nav>\n{body}\n"
                f"<footer>Generated by shapegen {__version__}. Self-contained: every figure is embedded; "
                f"the numbers are those of results.json next to this file.</footer>{script}</body></html>\n")

    def write(self, path: str | Path) -> Path:
        return write_text_atomic(path, self.render(), option="out")
