"""The one base of every config section, and the one formatter of validation errors.

Sections refuse unknown keys, NaN and infinity, and are frozen (a config is read, never
edited: ``--set`` and test conditions build a new one). Each root model carries a ``kind``
(``benchmark`` or ``knee``) that says which it is; :func:`tkrwear_cli.config.load.config_kind`
is the only place that infers it for a file that does not state it.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from tkrwear_cli.errors import TkrwearError


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


def format_validation_error(err, source: str) -> TkrwearError:
    """Turn a pydantic ``ValidationError`` into one line naming the file and field."""
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "(root)"
    msg = " ".join(str(first["msg"]).removeprefix("Value error, ").split())
    if first["type"] == "extra_forbidden":
        return TkrwearError(f"{source}: unknown key '{loc}'; expected one of the documented keys")
    if first["type"] == "missing":
        return TkrwearError(f"{source}: missing required key '{loc}'")
    got = first.get("input")
    got_s = "" if isinstance(got, (dict, list)) else f"; got {got!r}"
    return TkrwearError(f"{source}: field '{loc}': {msg}{got_s}")
