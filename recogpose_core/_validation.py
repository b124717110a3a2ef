"""One formatter for pydantic validation errors: the config loader's and the stages' messages.

A typo reads the same wherever params are validated, from a TOML table or from Python::

    config.toml: [segmenter] unknown key 'delta_fgg' for plugin 'howe_graphcut' (did you mean 'delta_fg'?); allowed keys: plugin, delta_fg, ...
    segmenter 'howe_graphcut': unknown key 'delta_fgg' (did you mean 'delta_fg'?); allowed keys: delta_fg, ...
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import pydantic

from ._merge import did_you_mean

__all__ = ["describe_error", "param_errors", "format_validation_error", "nested_model"]


def _key_str(key: Sequence) -> str:
    if not key:
        return ""
    out = str(key[0])
    for k in key[1:]:
        out += f"[{k}]" if isinstance(k, int) else f".{k}"
    return out


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def describe_error(err: Mapping[str, Any], *, table: str, key: Sequence, allowed: Sequence[str] | None,
                   context: str = "", tables: Sequence[str] = ()) -> str:
    """One pydantic error (an item of ``ValidationError.errors()``) as a readable clause.

    Parameters
    ----------
    err : Mapping
        The error.
    table : str
        The TOML table it is in (``"segmenter"``, ``"library.renderer.body"``), shown as
        ``[table]``; empty for none.
    key : sequence
        The key path inside that table.
    allowed : sequence of str or None, keyword-only
        The keys the table takes (listed on an unknown key, with a did-you-mean).
    context : str, keyword-only
        Appended to the key (``" for plugin 'howe_graphcut'"``).
    tables : sequence of str, keyword-only
        The top-level tables, for an unknown table of a whole config.
    """
    where = f"[{table}] " if table else ""
    typ = err.get("type")
    if typ == "extra_forbidden":
        name = _key_str(key) if key else ""
        if tables and not table and len(key) == 1 and isinstance(err.get("input"), dict):
            return f"unknown table [{name}]{did_you_mean(name, tables)}; allowed tables: {', '.join(tables)}"
        hint = did_you_mean(str(key[0]), allowed or []) if key else ""
        allow = f"; allowed keys: {', '.join(allowed)}" if allowed else "; this table takes no keys"
        return f"{where}unknown key {name!r}{context}{hint}{allow}"
    if typ == "missing":
        if len(key) > 1 and isinstance(key[-1], int):
            return f"{where}{_key_str(key[:-1])}{context}: too few items (item {key[-1]} is missing)"
        if list(key) == ["plugin"]:
            return f"{where}missing key 'plugin'; name the stage's plugin (`recogpose plugins` lists them)"
        if key:
            return f"{where}missing key {_key_str(key)!r}{context}"
        return f"missing table [{table}]"
    if not key and typ in ("model_type", "dict_type", "model_attributes_type"):
        return f"[{table}] must be a table, got {_short(err.get('input'))}" if table else \
            f"expected a table of params, got {_short(err.get('input'))}"
    name = _key_str(key)
    if not name and typ == "value_error":  # a check across keys: the input is the whole table
        msg = str(err.get("msg")).removeprefix("Value error, ")
        return f"{where}{context.strip()}: {msg}" if context else f"{where}{msg}"
    head = f"{where}{name}{context}: " if name else where
    return f"{head}{err.get('msg')} (got {_short(err.get('input'))})"


def nested_model(model: type[pydantic.BaseModel], loc: Sequence) -> tuple[type[pydantic.BaseModel], int]:
    """Deepest nested params model (a TOML sub-table) along ``loc``, and how many keys lead to it."""
    depth = 0
    while depth < len(loc) - 1:
        field = model.model_fields.get(str(loc[depth]))
        ann = getattr(field, "annotation", None)
        if not (isinstance(ann, type) and issubclass(ann, pydantic.BaseModel)):
            break
        model, depth = ann, depth + 1
    return model, depth


def param_errors(exc: pydantic.ValidationError, model: type[pydantic.BaseModel], *, table: str = "",
                 keys: Sequence[str] = (), context: str = "") -> list[str]:
    """Every error of validating ``model`` (a stage's ``Params``) as one clause each.

    An error inside a nested params model (a sub-table such as ``[library.renderer.body]``)
    names that sub-table and its keys. ``keys``: keys the table takes besides the model's
    fields (a config table's ``plugin``).
    """
    out = []
    for err in exc.errors():
        loc = list(err.get("loc", ()))
        sub, depth = nested_model(model, loc)
        if depth:
            where = ".".join(([table] if table else []) + [str(x) for x in loc[:depth]])
            allowed = list(sub.model_fields)
        else:
            where, allowed = table, list(keys) + list(model.model_fields)
        out.append(describe_error(err, table=where, key=loc[depth:], allowed=allowed, context=context))
    return out


def format_validation_error(where: str, exc: pydantic.ValidationError, model: type | None = None) -> str:
    """One line for a failed validation of ``model``: ``"<where>: <clause>; <clause>"``."""
    if model is None or not hasattr(model, "model_fields"):
        return f"{where}: " + "; ".join(
            describe_error(e, table="", key=list(e.get("loc", ())), allowed=None) for e in exc.errors())
    return f"{where}: " + "; ".join(param_errors(exc, model))
