"""Numbered notes below a table: a cell keeps its number, the how and the caveats go below it.

A table that puts a paragraph in a cell drowns the numbers a reader looks for; so the cell holds
the number, a status word and a reference such as ``[2]``, and note 2 holds the paragraph.  The
same text cited twice (the same caveat on two rows) is one note.
"""

from __future__ import annotations

__all__ = ["Notes", "brief_of_certificate", "brief_of_text"]


class Notes:
    """The numbered notes of one table, in the order first cited."""

    def __init__(self):
        self._texts: list[str] = []

    def cite(self, text: str) -> str:
        """`` [n]``, the reference to ``text`` (a new note unless the same text was cited)."""
        text = text.strip()
        if not text:
            return ""
        if text not in self._texts:
            self._texts.append(text)
        return f" [{self._texts.index(text) + 1}]"

    def lines(self) -> list[str]:
        """The notes as Markdown lines, ``[n] text`` each (a hard line break after each)."""
        return [f"[{i}] {t}  " for i, t in enumerate(self._texts, 1)]


def brief_of_certificate(e) -> str:
    """The short cell of a certificate's summary entry: its level, one status word, and what it
    certifies when that is not the plant (the caveat a reader must not miss)."""
    level = e.get("level", e.get("rho"))  # an SOS entry of an older summary has only its rho
    name = "level" if "level" in e else "rho"
    status = e.get("status", "") or "-"
    of = e.get("certifies")
    text = f"{name} {level:.5g}, {status}" if isinstance(level, (int, float)) and level > 0 else status
    caveats = (["Taylor truncation"] if e.get("truncated") else []) + ([of] if of and of not in ("plant",
                                                                                               "Taylor truncation") else [])
    return text + (f" ({' of the '.join(caveats)})" if caveats else "")


def brief_of_text(text: str, limit: int) -> str:
    """The head of a long cell: up to its first ``;`` (else cut at a word), at most ``limit``."""
    head = text.split(";")[0].strip()
    if len(head) <= limit:
        return head
    return head[:limit].rsplit(" ", 1)[0] + " ..."
