"""How much of what a client sent is ever repeated: a short prefix, and how long it was.

A 422 answer and an audit line both name the value they are about, and both are read by
people and stored: a 4 000-digit number or a 60 KiB string sent once must not come back
as a 4 KB answer, nor be written into the audit file in full for every try. Every value
that leaves through either is cut here to ``ECHO_CHARS`` characters of its text, an
ellipsis and its original length: ``"99999…(4000 chars)"``, so a reader still sees what it
began with and how much was left out. 64 characters hold any number a profile takes, a
payload or method name and a token's name with room to spare.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

ECHO_CHARS = 64
_LONG_WORD = re.compile(rf"\S{{{ECHO_CHARS + 1},}}")
_CLIPPED = re.compile(rf".{{0,{ECHO_CHARS}}}…\(\d+ (?:chars|bytes)\)", re.DOTALL)


def clip_text(text: str) -> str:
    """``text`` itself if short, else its first ``ECHO_CHARS`` characters, an ellipsis and
    its length; a text clipped before stays as it is."""
    if len(text) <= ECHO_CHARS or _CLIPPED.fullmatch(text):
        return text
    return f"{text[:ECHO_CHARS]}…({len(text)} chars)"


def clip_message(message: str) -> str:
    """A message with each overlong run of non-blanks (a value a validator spelled out)
    clipped; the words around it stay whole."""
    return _LONG_WORD.sub(lambda match: clip_text(match.group()), message)


def clip(value: Any) -> Any:
    """``value`` as JSON data no part of which spells out more than ``ECHO_CHARS``
    characters of input.

    An object keeps its shape (each key and value clipped), so a section of the profile
    stays readable field by field; a string, a long number or a list whose text is longer
    becomes the clipped text. A non-finite float becomes its name ("NaN", "Infinity"):
    JSON has no such number, and the reader needs to see that it was sent.
    """
    if isinstance(value, dict):
        return {clip_text(str(key)): clip(item) for key, item in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if value is None or isinstance(value, bool | float):
        return value
    if isinstance(value, str):
        return clip_text(value)
    if isinstance(value, int):
        return value if value.bit_length() < 200 else clip_text(str(value))
    text = json.dumps(value, default=str, allow_nan=True)
    return value if len(text) <= ECHO_CHARS else clip_text(text)
