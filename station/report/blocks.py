"""HTML building blocks of the report: sections, tables, tiles, figures as inline PNG."""

from __future__ import annotations

import base64
import html
import logging
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

from station.report import figures as figs

log = logging.getLogger(__name__)

# --- HTML building blocks ------------------------------------------------------------------------------------------


@cache
def asset(name: str) -> str:
    """A file shipped beside this module (the stylesheet, the script), inlined so the report is one file."""
    return resources.files(__package__).joinpath(name).read_text(encoding="utf-8")


def section(key: str, title: str, body: str) -> str:
    return f'<section id="{html.escape(key)}"><h2>{html.escape(title)}</h2>{body}</section>'


def kv_table(rows: list[tuple[str, str]]) -> str:
    cells = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" for k, v in rows)
    return f'<table class="kv">{cells}</table>'


def tiles(items: list[tuple[str, str, str]]) -> str:
    """Big-number tiles: (label, value, small print)."""
    cells = "".join(
        f'<div class="tile"><div class="label">{html.escape(a)}</div><div class="value">{html.escape(b)}</div>'
        f'<div class="extra">{html.escape(c)}</div></div>'
        for a, b, c in items
    )
    return f'<div class="tiles">{cells}</div>'


def table(head: list[str], rows: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


@dataclass
class RenderedFigure:
    key: str
    title: str
    caption: str
    png: bytes | None = None
    note: str | None = None


def render(key: str, title: str, caption: str, build: Any) -> RenderedFigure:
    """Run ``build() -> Figure | str`` (a string explains why there is no figure); never lets plotting sink the
    report: an exception becomes a note (and a log entry with the traceback)."""
    try:
        fig = build()
    except Exception as exc:  # a broken figure must not lose the rest of the report
        log.exception("report figure %r failed", key)
        return RenderedFigure(key, title, caption, note=f"figure not drawn: {type(exc).__name__}: {exc}")
    if isinstance(fig, str):
        return RenderedFigure(key, title, caption, note=fig)
    png = figs.png_bytes(fig)
    fig.clear()
    return RenderedFigure(key, title, caption, png=png)


def figure_html(f: RenderedFigure) -> str:
    if f.png is None:
        body = f'<p class="note">{html.escape(f.note or "no data")}</p>'
    else:
        data = base64.b64encode(f.png).decode("ascii")
        body = (
            f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(f.title)}" '
            f'data-file="fig_{f.key}.png"><figcaption>{html.escape(f.caption)}</figcaption></figure>'
        )
    return section(f.key, f.title, body)
