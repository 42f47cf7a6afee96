"""A self-contained HTML page (images embedded) and its results.json (ROS-free).

The lab fills an :class:`HtmlPage` with one section per handout question; every number
shown is also stored under the section's key in ``results.json``.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any, Sequence

__all__ = ['HtmlPage', 'fmt']

#: After load, the page marks <body> with how many images it has and how many decoded
#: (data-images, data-images-decoded): tools/screenshot_report.sh reads them.
_IMAGE_CHECK = ('addEventListener("load", () => { const images = [...document.images]; '
                'document.body.dataset.images = images.length; '
                'document.body.dataset.imagesDecoded = '
                'images.filter(image => image.complete && image.naturalWidth > 0).length; });')
_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 60rem; margin: 2rem auto; padding: 0 1rem;
       color: #222; line-height: 1.45; }
h1 { border-bottom: 2px solid #345; } h2 { margin-top: 2.2rem; color: #234; }
h3.real-loop { color: #5a3d00; border-top: 1px dashed #cc9; padding-top: 0.4rem; }
table { border-collapse: collapse; margin: 0.8rem 0; font-size: 0.92rem; }
th, td { border: 1px solid #bbb; padding: 0.25rem 0.6rem; text-align: right; }
th { background: #eef; } td:first-child, th:first-child { text-align: left; }
figure { margin: 1rem 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.88rem; color: #555; }
.note { background: #f6f6f0; border-left: 4px solid #cc9; padding: 0.4rem 0.8rem; }
.eq { font-family: 'DejaVu Serif', Georgia, serif; font-size: 1.05rem; margin-left: 1.5rem;
      white-space: pre-wrap; }
.answer { font-weight: 600; }
code { background: #f3f3f3; padding: 0 0.2rem; }
nav a { margin-right: 0.6rem; }
@media print {
  body { max-width: none; margin: 0; font-size: 10.5pt; }
  nav { display: none; }
  section.group { break-before: page; }
  section.group:first-of-type { break-before: auto; }
  figure, table, .eq { break-inside: avoid; }
  h2, h3 { break-after: avoid; }
  figure img { max-height: 22cm; border: none; }
}
"""


def fmt(value: Any, digits: int = 4) -> str:
    """Format a number with ``digits`` significant figures (text passes through).

    Float noise around zero (|x| < 1e-12) prints as 0, NaN and None as 'n/a'.
    """
    if value is None:
        return 'n/a'
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return 'n/a'
        if math.isinf(value):
            return '∞' if value > 0 else '−∞'
        if abs(value) < 1e-12:
            return '0'
        return f'{value:.{digits}g}'
    return str(value)


class HtmlPage:
    """Sections of HTML plus the numbers behind them.

    Parameters
    ----------
    title : str
        Page title.
    directory : path
        Where ``index.html`` and ``results.json`` are written.
    """

    def __init__(self, *, title: str, directory: str | Path) -> None:
        self.title = title
        self.directory = Path(directory)
        self.results: dict[str, Any] = {}
        self._sections: list[tuple[str, str, list[str | _Figure]]] = []
        self._groups: set[int] = set()

    def section(self, key: str, title: str, *, results: dict[str, Any] | None = None,
                group: bool = False) -> None:
        """Start a section, e.g. Q5, whose ``results`` are stored under ``key``.

        ``group`` starts a group of sections (a new printed page).
        """
        self._sections.append((key, title, []))
        if group:
            self._groups.add(len(self._sections) - 1)
        if results is not None:
            self.results[key] = results

    def heading(self, text: str, *, real_loop: bool = False) -> None:
        """Add a sub-heading; ``real_loop`` marks where the project goes beyond the handout."""
        css = ' class="real-loop"' if real_loop else ''
        self._body().append(f'<h3{css}>{html.escape(text)}</h3>')

    def equation(self, text: str) -> None:
        """Add a displayed expression in typeset plain text (Unicode, no network needed)."""
        self._body().append(f'<p class="eq">{html.escape(text)}</p>')

    def answer(self, question: str, reply: str) -> None:
        """Add a yes/no (or short) answer to one of the handout's questions."""
        self._body().append(f'<p>{html.escape(question)} <span class="answer">'
                            f'{html.escape(reply)}</span></p>')

    def _body(self) -> list[str | _Figure]:
        return self._sections[-1][2]

    def text(self, text: str) -> None:
        """Add a paragraph (plain text, escaped)."""
        self._body().append(f'<p>{html.escape(text)}</p>')

    def note(self, text: str) -> None:
        """Add a highlighted remark (plain text, escaped)."""
        self._body().append(f'<p class="note">{html.escape(text)}</p>')

    def code(self, text: str) -> None:
        """Preformatted text."""
        self._body().append(f'<pre>{html.escape(text)}</pre>')

    def table(self, header: Sequence[str], rows: Sequence[Sequence[Any]], *,
              digits: int = 4) -> None:
        """Add a table; numbers formatted to ``digits`` significant figures."""
        head = ''.join(f'<th>{html.escape(str(h))}</th>' for h in header)
        body = ''.join('<tr>' + ''.join(f'<td>{html.escape(fmt(v, digits))}</td>' for v in row)
                       + '</tr>' for row in rows)
        self._body().append(f'<table><tr>{head}</tr>{body}</table>')

    def figure(self, path: str | Path, caption: str) -> None:
        """Embed a PNG as a data URI, so the page stands alone.

        The file is read by :meth:`write`: it may still be being drawn now
        (:mod:`pms_ident.lab.rendering`).
        """
        self._body().append(_Figure(Path(path), caption))

    def write(self) -> Path:
        """Write index.html and results.json; return the page's path."""
        self.directory.mkdir(parents=True, exist_ok=True)
        nav = ' '.join(f'<a href="#{html.escape(key)}">{html.escape(key)}</a>'
                       for key, _, _ in self._sections)
        parts = [f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
                 f'<title>{html.escape(self.title)}</title><style>{_STYLE}</style></head>'
                 f'<body><h1>{html.escape(self.title)}</h1><nav>{nav}</nav>']
        for index, (key, title, body) in enumerate(self._sections):
            css = ' class="group"' if index in self._groups else ''
            parts.append(f'<section id="{html.escape(key)}"{css}><h2>{html.escape(key)}: '
                         f'{html.escape(title)}</h2>{"".join(map(str, body))}</section>')
        parts.append(f'<script>{_IMAGE_CHECK}</script></body></html>')
        page = self.directory / 'index.html'
        page.write_text('\n'.join(parts))
        (self.directory / 'results.json').write_text(
            json.dumps(_strict(self.results), indent=2, allow_nan=False) + '\n')
        return page


class _Figure:
    """A PNG of the page, read when the page is written (``str`` is its HTML)."""

    def __init__(self, path: Path, caption: str) -> None:
        self.path = path
        self.caption = caption

    def __str__(self) -> str:
        if not self.path.is_file():
            return f'<p class="note">{html.escape(f"figure missing: {self.path.name}")}</p>'
        data = base64.b64encode(self.path.read_bytes()).decode('ascii')
        caption = html.escape(self.caption)
        return (f'<figure><img alt="{caption}" src="data:image/png;base64,{data}">'
                f'<figcaption>{caption}</figcaption></figure>')


def _strict(value: Any) -> Any:
    """Plain JSON values: numpy to Python, NaN and infinity to None (strict JSON)."""
    if isinstance(value, dict):
        return {str(key): _strict(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(item) for item in value]
    if hasattr(value, 'tolist'):
        return _strict(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)
