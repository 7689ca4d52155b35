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


def _toml_value(v) -> str | None:
    if v is None or v == "(required)":
        return None
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        items = [_toml_value(x) for x in v]
        return "[" + ", ".join(i for i in items if i is not None) + "]"
    if isinstance(v, dict):
        return "{}" if not v else None
    return None


def defaults_toml(model: type[BaseModel], given: dict) -> str:
    """The sections and keys of ``model`` that a TOML file (parsed as ``given``) leaves out, as
    commented TOML with their defaults: ``# key = default  # unit, range: description``.

    Keys without a TOML default (unset optionals, tables of tables) are listed as
    ``# key = ...`` with their description, so that every key the schema accepts appears.
    """
    by_section: dict[str, list[dict]] = {}
    for r in keys(model):
        sec, _, leaf = r["key"].rpartition(".")
        node = given
        for part in r["key"].split("."):
            node = node.get(part, KeyError) if isinstance(node, dict) else KeyError
        if node is KeyError:
            by_section.setdefault(sec, []).append({**r, "leaf": leaf})
    out = []
    for sec, rows in sorted(by_section.items(), key=lambda kv: kv[0] != ""):  # top-level keys before any table
        out.append(f"# [{sec}]" if sec else "# (top level: before the first table)")
        for r in rows:
            v = _toml_value(r["default"])
            note = ", ".join(x for x in (r["unit"], r["range"]) if x)
            text = f"{note}: {r['description']}" if note and r["description"] else (note or r["description"])
            out.append(f"# {r['leaf']} = {v if v is not None else '...'}" + (f"  # {text}" if text else ""))
        out.append("")
    return "\n".join(out)


DEFAULTS_MARKER = "# ---- every other setting, with its default"


def with_commented_defaults(text: str, model: type[BaseModel]) -> str:
    """A design file's text followed by :func:`defaults_toml` of what it leaves out (replacing an older block)."""
    import tomllib

    head = text.split(DEFAULTS_MARKER)[0].rstrip() + "\n"
    return (head + "\n" + DEFAULTS_MARKER + " (commented; uncomment to change; `tkrwear config keys` describes "
            "them; regenerate: python scripts/design_defaults.py) ----\n" + defaults_toml(model, tomllib.loads(head)))
