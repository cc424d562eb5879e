"""Error text on one line, shared by ``pipeline`` and ``storage`` (imports nothing, so both may use it)."""

from __future__ import annotations


def one_line(what: BaseException | str) -> str:
    """``what`` on one line: every run of whitespace, newlines included, becomes one space.

    An exception gives its message, or its type's name when the message is
    empty; an OSError whose message leaves out its file name gets it in front.
    """
    if isinstance(what, BaseException):
        text = str(what) or type(what).__name__
        if isinstance(what, OSError) and what.filename and str(what.filename) not in text:
            text = f"{what.filename}: {text}"
    else:
        text = what
    return " ".join(text.split())


__all__ = ["one_line"]
