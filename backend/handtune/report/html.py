"""The report as one self-contained HTML page (figures as data: PNGs, its own small style
sheet), the same blocks as the PDF: what the dashboard's Report view shows, and what the
browser prints."""

from __future__ import annotations

import base64
from html import escape

from .data import Report
from .document import Block, blocks

STYLE = """
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
  color: #111827; margin: 0; padding: 1.2rem 1.6rem; max-width: 60rem; background: #fff; }
h1 { font-size: 1.6rem; margin: 0 0 0.2rem; }
.sub { color: #4b5563; margin: 0 0 1rem; }
h2 { font-size: 1.15rem; margin: 1.4rem 0 0.4rem; border-bottom: 1px solid #e5e7eb;
  padding-bottom: 0.2rem; }
h3 { font-size: 1rem; margin: 0.9rem 0 0.3rem; }
p { margin: 0.3rem 0 0.5rem; }
.muted { color: #4b5563; }
.warn { background: #fef3c7; border: 1px solid #d97706; padding: 0.4rem 0.6rem;
  border-radius: 4px; }
table { border-collapse: collapse; width: 100%; font-size: 0.9rem; margin: 0.3rem 0 0.6rem; }
th, td { text-align: left; vertical-align: top; padding: 0.2rem 0.45rem;
  border-bottom: 1px solid #e5e7eb; }
thead th { background: #f1f5f9; border-bottom: 1px solid #94a3b8; }
dl.facts { display: grid; grid-template-columns: max-content 1fr; gap: 0.15rem 1rem; margin: 0; }
dl.facts dt { font-weight: 600; } dl.facts dd { margin: 0; }
ul.verdicts { list-style: none; padding: 0; margin: 0.3rem 0 0.6rem; }
ul.verdicts li { margin: 0.2rem 0; display: flex; gap: 0.6rem; align-items: baseline; }
.verdict { display: inline-block; min-width: 8.5rem; text-align: center; color: #fff;
  font-weight: 600; border-radius: 3px; padding: 0 0.4rem; background: #4b5563; }
.verdict.better { background: #15803d; } .verdict.worse { background: #b91c1c; }
figure { margin: 0.4rem 0 0.9rem; } figure img { max-width: 100%; }
figcaption { color: #4b5563; font-size: 0.85rem; }
@media print { body { padding: 0; } h2 { break-after: avoid; } figure { break-inside: avoid; } }
"""


def _block(block: Block) -> str:
    if block.kind == "title":
        return f"<h1>{escape(block.text)}</h1><p class='sub'>{escape(block.sub)}</p>"
    if block.kind in ("h2", "h3"):
        return f"<{block.kind}>{escape(block.text)}</{block.kind}>"
    if block.kind == "p":
        cls = f" class='{block.style}'" if block.style else ""
        return f"<p{cls}>{escape(block.text)}</p>"
    if block.kind == "facts":
        items = "".join(f"<dt>{escape(str(k))}</dt><dd>{escape(str(v))}</dd>"
                        for k, v in block.rows or [])
        return f"<dl class='facts'>{items}</dl>"
    if block.kind == "table":
        head = "".join(f"<th scope='col'>{escape(h)}</th>" for h in block.head)
        body = "".join("<tr>" + "".join(f"<td>{escape(str(c))}</td>" for c in row) + "</tr>"
                       for row in block.rows or [])
        return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
    if block.kind == "verdicts":
        items = "".join(
            f"<li data-verdict='{escape(v.get('verdict', ''))}'><span class='verdict "
            f"{escape(v.get('verdict', '').replace(' ', '-'))}'>{escape(v.get('verdict', ''))}"
            f"</span><span>{escape(v.get('text', ''))}</span></li>" for v in block.rows or [])
        return f"<ul class='verdicts'>{items}</ul>"
    if block.kind == "figure" and block.png:
        data = base64.b64encode(block.png).decode()
        return (f"<figure><img alt='{escape(block.text, quote=True)}' "
                f"src='data:image/png;base64,{data}'><figcaption>{escape(block.text)}"
                "</figcaption></figure>")
    return ""


def render_html(report: Report) -> str:
    title = f"Decoder fitting report — {report.participant}"
    body = "\n".join(_block(b) for b in blocks(report))
    return (f"<!doctype html><html lang='en'><head><meta charset='utf-8'>"
            f"<title>{escape(title)}</title><style>{STYLE}</style></head>"
            f"<body>{body}</body></html>")
