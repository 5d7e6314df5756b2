"""Reading numbers and media types out of headers, query strings and path parts, strictly:
``str.isdigit`` accepts "²" and "٣", and ``int`` accepts "1_0"."""

from __future__ import annotations


def ascii_int(text: str, max_digits: int = 18) -> int | None:
    """The non-negative integer ``text`` spells in ASCII digits (at most ``max_digits``, so
    that it fits SQLite's 64-bit INTEGER), else None."""
    text = text.strip()
    if not (0 < len(text) <= max_digits and text.isascii() and text.isdigit()):
        return None
    return int(text)


def is_json(content_type: str) -> bool:
    """Whether a ``Content-Type`` value is JSON (``application/json``, ``...+json``)."""
    media = content_type.split(";")[0].strip().lower()
    return media == "application/json" or (media.startswith("application/")
                                            and media.endswith("+json"))
