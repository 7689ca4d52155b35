"""Reading a text file the user named (config, measured CSV, waveform CSV): one line on any failure."""

from __future__ import annotations

from pathlib import Path

from tkrwear_cli.errors import TkrwearError


def read_user_text(path: str | Path, expected: str) -> str:
    """The UTF-8 text of ``path``, or a :class:`TkrwearError` naming the file and ``expected``
    (e.g. ``"a TOML config"``): not found (or a folder), unreadable, not UTF-8, or binary (NUL bytes)."""
    path = Path(path)
    if not path.is_file():
        raise TkrwearError(f"{path}: file not found; expected {expected}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise TkrwearError(f"{path}: not a text file (byte {e.start} is not UTF-8); expected {expected}") from None
    except OSError as e:
        raise TkrwearError(f"{path}: cannot be read ({e.strerror}); expected {expected}, readable") from None
    if "\x00" in text:
        raise TkrwearError(f"{path}: holds NUL bytes (a binary file); expected {expected}")
    return text
