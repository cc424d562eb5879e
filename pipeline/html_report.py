"""Pieces of the self-contained HTML reports (``nes analyze``, ``nes report``): tables and embedded PNGs."""

from __future__ import annotations

import base64
import html
from pathlib import Path

STYLE = (
    "body{font-family:sans-serif;max-width:1150px;margin:auto;padding:1em}"
    "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:2px 6px;"
    "font-size:0.9em;text-align:right}img{max-width:100%;border:1px solid #ddd}"
    "pre{background:#f6f6f6;padding:0.5em;font-size:0.85em;overflow-x:auto}"
)


def head(title: str) -> str:
    """The page's opening up to <body>."""
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{STYLE}</style></head><body>"
    )


def table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """An HTML table of ``rows``; columns are (key, title, format spec), "–" for a missing value."""
    header = "".join(f"<th>{html.escape(title)}</th>" for _, title, _ in columns)
    body = []
    for row in rows:
        cells = []
        for key, _, fmt in columns:
            value = row.get(key)
            text = "–" if value is None else (format(value, fmt) if fmt and not isinstance(value, str) else str(value))
            cells.append(f"<td>{html.escape(text)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{header}</tr>{''.join(body)}</table>"


def figure(path: Path, name: str, caption: str) -> str:
    """A heading and the PNG at ``path`` embedded as base64 (the page needs no other file)."""
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f"<h2>{html.escape(caption)}</h2><img alt='{html.escape(name)}' src='data:image/png;base64,{data}'>"


__all__ = ["figure", "head", "table"]
