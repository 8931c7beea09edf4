"""Text from outside (a robot, the broker, a blob server, an error about them), made safe to show.

Rendered literally everywhere: widgets showing such text have ``markup=False`` (so ``[/]`` cannot
crash a widget and ``[@click=...]`` cannot carry an action) and the text itself loses every
character a terminal would act on: C0 controls (ESC starts ``ESC[2J``, OSC 52 clipboard writes,
OSC 8 links), DEL, C1 controls (a lone CSI), and the bidirectional overrides that reorder what
the operator reads.
"""

from __future__ import annotations

#: Each becomes U+FFFD; newlines are kept (or turned into spaces with ``oneline``).
_UNSAFE = ([c for c in range(0x20) if c != 0x0A] + [0x7F] + list(range(0x80, 0xA0))
           + [0x200E, 0x200F, *range(0x202A, 0x202F), *range(0x2066, 0x206A)])
_TABLE = dict.fromkeys(_UNSAFE, "\ufffd")
_ONELINE = _TABLE | {0x0A: " "}


def literal(text: object, *, oneline: bool = False, limit: int = 2000) -> str:
    """``text`` as a string a terminal shows as it is, at most ``limit`` characters."""
    shown = str(text)
    if len(shown) > limit:
        shown = shown[: limit - 1] + "…"
    return shown.translate(_ONELINE if oneline else _TABLE)
