"""The report as a PDF (ReportLab's platypus: flowing text, tables, the PNG figures), A4, with
the participant, decoder and "page n of m" on every page. Text is set in DejaVu Sans, the font
matplotlib ships, so −, →, ± and Šidák print on any machine."""

from __future__ import annotations

import html
import io
from pathlib import Path

from .data import Report
from .document import Block, blocks

VERDICT_COLOURS = {"better": "#15803d", "worse": "#b91c1c"}
NEUTRAL = "#4b5563"
_FONTS: dict[str, str] = {}


def _fonts() -> tuple[str, str]:
    """(regular, bold) font names, registered once."""
    if not _FONTS:
        import matplotlib
        from reportlab.pdfbase import pdfmetrics
        from reportlab.pdfbase.ttfonts import TTFont

        ttf = Path(matplotlib.get_data_path()) / "fonts" / "ttf"
        try:
            pdfmetrics.registerFont(TTFont("DejaVuSans", str(ttf / "DejaVuSans.ttf")))
            pdfmetrics.registerFont(TTFont("DejaVuSans-Bold", str(ttf / "DejaVuSans-Bold.ttf")))
            _FONTS.update(regular="DejaVuSans", bold="DejaVuSans-Bold")
        except Exception:  # noqa: BLE001 - fall back to the built-in font
            _FONTS.update(regular="Helvetica", bold="Helvetica-Bold")
    return _FONTS["regular"], _FONTS["bold"]


def _styles():
    from reportlab.lib import colors
    from reportlab.lib.styles import ParagraphStyle

    regular, bold = _fonts()
    base = ParagraphStyle("base", fontName=regular, fontSize=9, leading=12)
    return {
        "title": ParagraphStyle("title", parent=base, fontName=bold, fontSize=18, leading=22,
                                spaceAfter=2),
        "sub": ParagraphStyle("sub", parent=base, textColor=colors.HexColor(NEUTRAL),
                              spaceAfter=8),
        "h2": ParagraphStyle("h2", parent=base, fontName=bold, fontSize=12.5, leading=16,
                             spaceBefore=10, spaceAfter=4,
                             textColor=colors.HexColor("#0f172a")),
        "h3": ParagraphStyle("h3", parent=base, fontName=bold, fontSize=10, leading=13,
                             spaceBefore=6, spaceAfter=3),
        "p": ParagraphStyle("p", parent=base, spaceAfter=4),
        "muted": ParagraphStyle("muted", parent=base, textColor=colors.HexColor(NEUTRAL),
                                spaceAfter=4),
        "warn": ParagraphStyle("warn", parent=base, backColor=colors.HexColor("#fef3c7"),
                               borderColor=colors.HexColor("#d97706"), borderWidth=0.8,
                               borderPadding=4, spaceBefore=4, spaceAfter=8),
        "cell": ParagraphStyle("cell", parent=base, fontSize=8, leading=10),
        "cellb": ParagraphStyle("cellb", parent=base, fontName=bold, fontSize=8, leading=10),
        "caption": ParagraphStyle("caption", parent=base, fontSize=8, leading=10,
                                  textColor=colors.HexColor(NEUTRAL), spaceAfter=8),
    }


def _esc(text: object) -> str:
    return html.escape(str(text), quote=False)


def _table(block: Block, styles, width: float):
    from reportlab.lib import colors
    from reportlab.platypus import Paragraph, Table, TableStyle

    head = [Paragraph(_esc(h), styles["cellb"]) for h in block.head]
    body = [[Paragraph(_esc(c), styles["cell"]) for c in row] for row in block.rows or []]
    if not body:
        body = [[Paragraph("—", styles["cell"])] + [""] * (len(head) - 1)]
    widths = [f * width for f in block.widths] if block.widths else None
    table = Table([head, *body], colWidths=widths, repeatRows=1)
    table.setStyle(TableStyle([
        ("BACKGROUND", (0, 0), (-1, 0), colors.HexColor("#f1f5f9")),
        ("LINEBELOW", (0, 0), (-1, 0), 0.6, colors.HexColor("#94a3b8")),
        ("LINEBELOW", (0, 1), (-1, -1), 0.25, colors.HexColor("#e2e8f0")),
        ("VALIGN", (0, 0), (-1, -1), "TOP"),
        ("TOPPADDING", (0, 0), (-1, -1), 2),
        ("BOTTOMPADDING", (0, 0), (-1, -1), 2),
    ]))
    return table


def _facts(block: Block, styles, width: float):
    from reportlab.platypus import Paragraph, Table, TableStyle

    rows = [[Paragraph(_esc(k), styles["cellb"]), Paragraph(_esc(v), styles["cell"])]
            for k, v in block.rows or []]
    table = Table(rows, colWidths=[0.26 * width, 0.74 * width])
    table.setStyle(TableStyle([("VALIGN", (0, 0), (-1, -1), "TOP"),
                               ("TOPPADDING", (0, 0), (-1, -1), 1),
                               ("BOTTOMPADDING", (0, 0), (-1, -1), 1)]))
    return table


def _verdicts(block: Block, styles, width: float):
    from reportlab.lib import colors
    from reportlab.platypus import Paragraph, Table, TableStyle

    rows, style = [], [("VALIGN", (0, 0), (-1, -1), "MIDDLE"),
                       ("TOPPADDING", (0, 0), (-1, -1), 2),
                       ("BOTTOMPADDING", (0, 0), (-1, -1), 2)]
    for i, v in enumerate(block.rows or []):
        word = v.get("verdict", "")
        colour = VERDICT_COLOURS.get(word, NEUTRAL)
        rows.append([Paragraph(f'<font color="#ffffff">{_esc(word)}</font>', styles["cellb"]),
                     Paragraph(_esc(v.get("text", "")), styles["cell"])])
        style.append(("BACKGROUND", (0, i), (0, i), colors.HexColor(colour)))
    table = Table(rows, colWidths=[0.17 * width, 0.83 * width])
    table.setStyle(TableStyle(style))
    return table


def render_pdf(report: Report) -> bytes:
    """The report's PDF bytes."""
    from reportlab.lib.pagesizes import A4
    from reportlab.lib.units import cm
    from reportlab.platypus import (
        Image,
        KeepTogether,
        Paragraph,
        SimpleDocTemplate,
        Spacer,
    )

    styles = _styles()
    regular, _ = _fonts()
    out = io.BytesIO()
    margin = 1.7 * cm
    doc = SimpleDocTemplate(out, pagesize=A4, leftMargin=margin, rightMargin=margin,
                            topMargin=1.9 * cm, bottomMargin=1.6 * cm,
                            title="Decoder fitting report",
                            author=f"handtune {report.version}",
                            subject=f"{report.participant}, decoder {report.decoder.get('id')}")
    width = A4[0] - 2 * margin
    story = []
    for block in blocks(report):
        if block.kind == "title":
            story += [Paragraph(_esc(block.text), styles["title"]),
                      Paragraph(_esc(block.sub), styles["sub"])]
        elif block.kind in ("h2", "h3"):
            story.append(Paragraph(_esc(block.text), styles[block.kind]))
        elif block.kind == "p":
            story.append(Paragraph(_esc(block.text), styles[block.style or "p"]))
        elif block.kind == "facts":
            story += [_facts(block, styles, width), Spacer(1, 4)]
        elif block.kind == "table":
            story += [_table(block, styles, width), Spacer(1, 6)]
        elif block.kind == "verdicts":
            story += [_verdicts(block, styles, width), Spacer(1, 6)]
        elif block.kind == "figure" and block.png:
            image = Image(io.BytesIO(block.png))
            scale = min(width / image.imageWidth, 12 * cm / image.imageHeight)
            image.drawWidth, image.drawHeight = image.imageWidth * scale, image.imageHeight * scale
            story.append(KeepTogether([image, Paragraph(_esc(block.text), styles["caption"])]))

    label = f"handtune fitting report · {report.participant} · decoder {report.decoder.get('id')}"

    def decorate(canvas, document):
        canvas.saveState()
        canvas.setFont(regular, 7.5)
        canvas.setFillGray(0.35)
        canvas.drawString(margin, A4[1] - 1.15 * cm, label)
        canvas.drawString(margin, 0.9 * cm, f"made {report.generated}")
        canvas.restoreState()

    from reportlab.pdfgen.canvas import Canvas

    class Numbered(Canvas):
        """Writes "page n of m" once the number of pages is known."""

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self._pages: list[dict] = []

        def showPage(self):
            self._pages.append(dict(self.__dict__))
            self._startPage()

        def save(self):
            for state in self._pages:
                self.__dict__.update(state)
                self.setFont(regular, 7.5)
                self.setFillGray(0.35)
                self.drawRightString(A4[0] - margin, 0.9 * cm,
                                     f"page {self._pageNumber} of {len(self._pages)}")
                super().showPage()
            super().save()

    doc.build(story, onFirstPage=decorate, onLaterPages=decorate, canvasmaker=Numbered)
    return out.getvalue()
