"""The one schema mechanism: pydantic v2 models for sensor specs and T3 configs, with one-line errors.

Models derive from `Schema` (unknown keys refused, no type coercion beyond int -> float, finite numbers only).
`check(model, data, source)` validates and turns the first problem into one `UserError` that names the source,
the dotted field and what is allowed, e.g. `my.yaml: field 'gel.nu': 0.7: must be < 0.5 (Poisson's ratio)`.
"""
import difflib
import typing
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from tacsim.errors import UserError
from tacsim.io import short_repr


class Schema(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, validate_default=False)


# Reusable field types.
Number = Annotated[float, Field(allow_inf_nan=False)]
Unit = Annotated[float, Field(ge=0.0, le=1.0)]
RGB = Annotated[list[Unit], Field(min_length=3, max_length=3, description="an RGB colour, 3 numbers in [0, 1]")]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3, description="3 numbers")]
# Names that become module keys or sample-key parts (sensors, encoders): no dots, no slashes.
PlainName = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$",
                                 description="a plain name: letters, digits, '_', '-', at most 64 characters")]
# Names that become one folder name (run.name): dots allowed between other characters, never '/' or '..'.
FolderName = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_+-]*(\.[A-Za-z0-9_+-]+)*$", max_length=128,
                                  description="a plain folder name: letters, digits, '_', '+', '-', '.', no '/' "
                                              "or '..'; use run.out_dir for a path")]


def _fmt_loc(loc):
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _inner_model(annotation):
    """The Schema class inside an annotation (Optional[X], list[X], Annotated[X, ...]), or None."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _inner_model(arg)
        if found is not None:
            return found
    return None


def _walk(model, loc):
    """(model class, field info) at `loc` (the field info is None for a list index or an unknown key)."""
    info = None
    for part in loc:
        if isinstance(part, int):
            continue
        if model is None or part not in model.model_fields:
            return model, None
        info = model.model_fields[part]
        model = _inner_model(info.annotation) or model
    return model, info


def _constraints(info):
    """The allowed interval from a field's metadata, e.g. 'in [0, 0.5)'; '' when it has no bounds."""
    if info is None:
        return ""
    bound = {}
    for m in info.metadata:
        for attr in ("ge", "gt", "le", "lt"):
            if getattr(m, attr, None) is not None:
                bound[attr] = getattr(m, attr)
    if not bound:
        return ""
    lo = ("[", bound["ge"]) if "ge" in bound else ("(", bound.get("gt", float("-inf")))
    hi = ("]", bound["le"]) if "le" in bound else (")", bound.get("lt", float("inf")))
    return f"in {lo[0]}{lo[1]:g}, {hi[1]:g}{hi[0]}"


def _doc(info):
    return f" ({info.description})" if info is not None and info.description else ""


def describe(error, model):
    """One line for one pydantic error dict."""
    loc = tuple(error["loc"])
    where = _fmt_loc(loc)
    kind = error["type"]
    if kind == "extra_forbidden":
        parent, _ = _walk(model, loc[:-1])
        allowed = list(parent.model_fields) if parent is not None else []
        hint = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        inside = _fmt_loc(loc[:-1])
        return (f"unknown key '{where}'" + (f" (did you mean '{hint[0]}'?)" if hint else "")
                + f"; allowed keys {f'in {inside!r}' if inside else 'at the top level'}: {', '.join(allowed)}")
    # errors inside a list item point at the item; the field's own constraints describe it
    field_loc = loc[:-1] if loc and isinstance(loc[-1], int) else loc
    _, info = _walk(model, field_loc)
    prefix = f"field '{where}'" if where else "top level"
    if kind == "missing":
        return f"{prefix}: missing; required{_doc(info)}"
    value = short_repr(error.get("input"))
    expected = error.get("msg", kind).removeprefix("Value error, ")
    expected = expected.removeprefix("Input should be ").replace("a valid integer", "an integer").replace("a valid ", "a ").replace(" after validation", "")
    if kind.startswith(("greater_than", "less_than")):
        return f"{prefix}: {value} is out of range; allowed: {_constraints(info) or expected}{_doc(info)}"
    if kind == "literal_error":
        return f"{prefix}: {value} is not allowed; allowed: {expected}{_doc(info)}"
    if kind.endswith(("_type", "_parsing", "_from_float")) or kind in ("finite_number", "model_type"):
        return f"{prefix}: {value} has the wrong type; allowed: {expected}{_doc(info)}"
    if kind in ("too_short", "too_long"):
        return f"{prefix}: {value} has the wrong length; {expected[0].lower() + expected[1:]}{_doc(info)}"
    return f"{prefix}: {value}: {expected}{_doc(info)}"


def check(model, data, source):
    """Validate plain data against a Schema class; the first problem becomes one UserError naming `source`."""
    if not isinstance(data, dict):
        raise UserError(f"{source}: expected a mapping with keys {', '.join(model.model_fields)}, "
                        f"got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as e:
        errors = e.errors(include_url=False)
        # report unknown keys first: a misspelt key also shows up as a 'missing' required one
        errors.sort(key=lambda err: err["type"] != "extra_forbidden")
        raise UserError(f"{source}: {describe(errors[0], model)}") from None


__all__ = ["Schema", "Field", "Number", "Unit", "RGB", "Vec3", "check", "describe"]
