"""Every key a config accepts, from the schema itself: name, value, default, range, choices, text.

``keys(model)`` walks a root model (``RunConfig`` or ``KneeRunConfig``) and its sections and
returns one row per leaf key; ``show(cfg)`` adds the effective value. The CLI prints them
(``tkrwear config keys`` / ``tkrwear config show``), so what ``--set`` accepts is discoverable.
"""

from __future__ import annotations

import typing

import annotated_types
from pydantic import BaseModel
from pydantic_core import PydanticUndefined

_BOUNDS = (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))


def _section_types(annotation) -> list[type]:
    """The BaseModel classes an annotation can hold (a section, a union of sections, an Optional one)."""
    args = typing.get_args(annotation) or (annotation,)
    out = []
    for a in args:
        if isinstance(a, type) and issubclass(a, BaseModel):
            out.append(a)
        elif typing.get_args(a):
            out += _section_types(a)
    return out


def _type_text(annotation) -> str:
    if typing.get_origin(annotation) is typing.Literal:
        return " | ".join(repr(a) for a in typing.get_args(annotation))
    args = typing.get_args(annotation)
    if args and typing.get_origin(annotation) in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return " | ".join(_type_text(a) for a in args)
    return getattr(annotation, "__name__", str(annotation)).replace("NoneType", "None")


def _range(field) -> str:
    parts = []
    for m in field.metadata:
        if not isinstance(m, annotated_types.BaseMetadata):
            continue
        for attr, sym in _BOUNDS:
            v = getattr(m, attr, None)
            if v is not None:
                parts.append(f"{sym} {v:g}" if isinstance(v, (int, float)) else f"{sym} {v}")
    return ", ".join(parts)


def _unit(name: str) -> str:
    for suffix, unit in (("_mm3_per_nm", "mm^3/(N m)"), ("_n_per_mm", "N/mm"), ("_mm2", "mm^2"), ("_mm3", "mm^3"), ("_mm", "mm"), ("_deg", "deg"), ("_mpa", "MPa"),
                         ("_n", "N"), ("_mc", "Mc"), ("_s", "s"), ("_nmm", "N mm"), ("_ratio", "1")):
        if name.endswith(suffix):
            return unit
    return ""


def keys(model: type[BaseModel], prefix: str = "") -> list[dict]:
    """One row per leaf key: ``key``, ``type``, ``default``, ``range``, ``unit``, ``description``."""
    rows = []
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        sections = _section_types(field.annotation)
        if sections:
            for sec in sections:
                label = f" ({sec.__name__})" if len(sections) > 1 else ""
                sub = keys(sec, f"{key}.")
                for r in sub:
                    r["section_variant"] = sec.__name__ if label else r.get("section_variant")
                rows += sub
            continue
        default = field.default if field.default is not PydanticUndefined else (
            field.default_factory() if field.default_factory else "(required)")
        rows.append({"key": key, "type": _type_text(field.annotation), "default": default,
                     "range": _range(field), "unit": _unit(name), "description": field.description or ""})
    return rows


def show(cfg: BaseModel) -> list[dict]:
    """:func:`keys` of ``cfg``'s model with the effective ``value`` of each key."""
    from tkrwear_cli.config.load import config_to_dict

    data = config_to_dict(cfg)
    out = []
    for r in keys(type(cfg)):
        node = data
        for p in r["key"].split("."):
            node = node.get(p, None) if isinstance(node, dict) else None
        out.append({**r, "value": node})
    return out
