"""Wear laws built from a run config's ``wear`` section: the one factory of the registry.

``law_factory(wear, contact, k_by_surface)`` returns ``surface -> WearLaw`` for
``wear.law``. The parameters of a surface are, in increasing precedence, the dataclass
defaults of the law's parameters, what the run config implies for the surface
(``WearLaw.surface_defaults``: energy_mo's MM and mu per surface, Archard's k from identify-k)
and the user's ``[wear.params.<law>]`` table. Each law takes the run options it uses from the
section itself (``WearLaw.from_config``: energy_mo's ``periodic_rtol``); no law is special-cased
here. Every ``wear.params`` key is honoured or refused with one line.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.wear.laws import WEAR_LAWS, WearLaw


def check_params(wear) -> None:
    """Refuse ``wear.params`` tables for a law other than ``wear.law`` and unknown keys."""
    if wear.law not in WEAR_LAWS:
        raise TkrwearError(f"wear.law = {wear.law!r}: expected one of {', '.join(sorted(WEAR_LAWS))}")
    for name, table in wear.params.items():
        if name != wear.law:
            raise TkrwearError(f"wear.params.{name}: given, but wear.law = {wear.law!r} would ignore it; set "
                               f"wear.law = {name!r} or remove the table")
        fields = [f.name for f in dataclasses.fields(WEAR_LAWS[name].params_type)]
        for key in table:
            if key not in fields:
                raise TkrwearError(f"wear.params.{name}.{key}: unknown parameter; expected one of {', '.join(fields)}")


def law_factory(wear, contact, k_by_surface: dict | None = None) -> Callable[[str], WearLaw]:
    """``surface -> WearLaw`` for ``wear.law`` (module docstring)."""
    check_params(wear)
    cls = WEAR_LAWS[wear.law]
    given = dict(wear.params.get(wear.law, {}))

    def factory(surface: str) -> WearLaw:
        values = {**cls.surface_defaults(wear, contact, surface, k_by_surface), **given}
        try:
            params = cls.params_type(**values)
        except TypeError:
            missing = [f.name for f in dataclasses.fields(cls.params_type)
                       if f.name not in values and f.default is dataclasses.MISSING]
            raise TkrwearError(f"wear.law = {wear.law!r} needs {', '.join(missing)} for the {surface} surface: "
                               f"give wear.params.{wear.law}.{missing[0]}{cls.missing_hint}") from None
        return cls.from_config(params, wear)

    return factory


def parameter_sources(wear, contact, surface: str, k_by_surface: dict | None = None) -> dict:
    """Where each parameter of ``surface`` came from: ``wear.params``, ``run config`` or ``default``."""
    cls = WEAR_LAWS[wear.law]
    given = wear.params.get(wear.law, {})
    implied = cls.surface_defaults(wear, contact, surface, k_by_surface)
    return {f.name: "wear.params" if f.name in given else "run config" if f.name in implied else "default"
            for f in dataclasses.fields(cls.params_type)}
