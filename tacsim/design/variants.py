"""Variants of a base sensor: `--vary KEY=V1,V2` (cartesian product over every --vary) or several spec files."""
import itertools
from dataclasses import dataclass, field

from tacsim.errors import UserError
from tacsim.io import parse_value, short_repr, split_values

DEFAULT = "default"  # a --vary value meaning "the base spec's own value"


@dataclass(frozen=True)
class Variant:
    name: str                       # what the tables and plots call it
    base: str                       # sensor name or spec file
    overrides: tuple = ()           # ((dotted key, value), ...) on top of the base
    settings: dict = field(default_factory=dict, hash=False, compare=False)  # {varied key: value} for plots

    def spec(self, extra=None):
        """The validated spec dict (UserError naming the field otherwise)."""
        from tacsim.sensors import load_spec

        return load_spec(self.base, {**dict(self.overrides), **(extra or {})})


def parse_vary(text):
    """'gel.thickness_mm=1,2,3' -> ('gel.thickness_mm', [1, 2, 3]); values are read as --set reads them
    (tacsim.io.parse_value: YAML, 'none' is null), commas inside [..] belong to a value ('default': the base's)."""
    key, sep, values = str(text).partition("=")
    key = key.strip()
    if not sep or not key or not values.strip():
        raise UserError(f"--vary {short_repr(text)}: expected KEY=V1,V2,... (e.g. gel.thickness_mm=1,2,3)")
    out = []
    for v in split_values(values):
        v = v.strip()
        out.append(DEFAULT if v.lower() == DEFAULT else parse_value(v, f"--vary {key}"))
    if len(set(map(repr, out))) != len(out):
        raise UserError(f"--vary {key}: a value is given twice")
    return key, out


def build_variants(base, varies=(), specs=()):
    """The variants to measure, each validated like any spec. base: sensor name/spec (for --vary);
    specs: spec files or names compared as they are."""
    if specs and varies:
        raise UserError("--spec and --vary: give one (several specs to compare, or one --sensor with --vary)")
    if specs:
        variants = [Variant(name=str(s), base=str(s), settings={"spec": str(s)}) for s in specs]
    else:
        if base is None:
            raise UserError("--sensor: needed with --vary (the base design)")
        axes = [parse_vary(v) for v in varies]
        keys = [k for k, _ in axes]
        if len(set(keys)) != len(keys):
            raise UserError(f"--vary: a key is varied twice ({', '.join(sorted(k for k in keys if keys.count(k) > 1))})")
        variants = []
        for combo in itertools.product(*(vals for _, vals in axes)):
            ov = tuple((k, v) for k, v in zip(keys, combo) if v != DEFAULT)
            name = ", ".join(f"{k}={_fmt(v)}" for k, v in zip(keys, combo)) or str(base)
            variants.append(Variant(name=name, base=str(base), overrides=ov, settings=dict(zip(keys, combo))))
    if len(variants) < 1:
        raise UserError("design: nothing to compare")
    for v in variants:
        try:
            v.spec()
        except UserError as e:
            raise UserError(f"variant {v.name}: {e}") from None
    return variants


def _fmt(v):
    return "none" if v is None else f"{v:g}" if isinstance(v, float) else str(v)
