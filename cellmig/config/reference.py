"""The config reference (docs/config-reference.md), generated from the schema itself."""
from __future__ import annotations

from cellmig.core.registry import Param

from .schema import SCHEMA, Typed


def _row(p: Param) -> str:
    unit = p.unit or ""
    default = "required" if p.required else ("—" if p.default is None else f"`{p.default}`")
    rng = []
    if p.minimum is not None:
        rng.append(("> " if p.exclusive_minimum else "≥ ") + f"{p.minimum:g}")
    if p.maximum is not None:
        rng.append(f"≤ {p.maximum:g}")
    if p.choices:
        rng.append(", ".join(map(str, p.choices)))
    return f"| `{p.name}` | {p.kind} | {unit} | {default} | {'; '.join(rng)} | {p.doc} |"


HEAD = "| key | kind | unit | default | range | meaning |\n|---|---|---|---|---|---|"


def _typed_section(key: str, spec: Typed) -> list[str]:
    """A section picked by `type:` as a whole: the keys every type takes, then each built-in
    type's own parameters and what it declares (dimension, regions, defaults)."""
    out = [f"## `{key}`", "", spec.doc, "", HEAD,
           f"| `type` | str | | `{spec.default_type}` | {', '.join(spec.registry.names())} | registered type |"]
    out += [_row(p) for p in spec.common.values()] + [""]
    for name in spec.registry.names():
        e = spec.registry.entry(name)
        if e.source != "built-in":
            continue
        out += [f"### `{key}` type `{name}`", "", (e.cls.__doc__ or "").strip().split("\n")[0], ""]
        if hasattr(e.cls, "describe_type"):
            facts = e.cls.describe_type()
            def text(v):
                return (", ".join(v) or "none") if isinstance(v, list) else str(v)
            out += ["; ".join(f"{k.replace('_', ' ')}: {text(v)}" for k, v in facts.items()) + ".", ""]
        if e.cls.params:
            out += [HEAD] + [_row(q) for q in e.cls.params] + [""]
    return out


def markdown() -> str:
    from cellmig.config import load_builtins
    load_builtins()
    out = ["# Config reference", "",
           "Generated from the schema by `python -m cellmig.config.reference` (a test keeps it current).",
           "Quantities carry units (`\"2.5 kPa\"`, `\"0.3 um^2/s\"`, `\"8 h\"`); values are stored in μm, s, nN, kPa.",
           "Typed sections pick a registered type with `type:`; `cellmig plugins` lists the types installed now.", ""]
    for key, spec in SCHEMA.items():
        if isinstance(spec, Param):
            continue
        if isinstance(spec, Typed):      # a section that is itself typed (the domain)
            out += _typed_section(key, spec)
            continue
        out += [f"## `{key}`", "", HEAD]
        typed = []
        for k, p in spec.items():
            if isinstance(p, Typed):
                out.append(f"| `{k}` | typed | | `{p.default_type or '(by domain dimension)'}` | | {p.doc} |")
                typed.append((k, p))
            else:
                out.append(_row(p))
        out.append("")
        for k, p in typed:
            for name in p.registry.names():
                e = p.registry.entry(name)
                if e.source != "built-in":
                    continue
                out += [f"### `{key}.{k}` type `{name}`", "", (e.cls.__doc__ or "").strip().split("\n")[0], ""]
                if e.cls.params:
                    out += [HEAD] + [_row(q) for q in e.cls.params] + [""]
    top = [p for p in SCHEMA.values() if isinstance(p, Param)]
    out += ["## top level", "", HEAD] + [_row(p) for p in top] + [""]
    return "\n".join(out)


if __name__ == "__main__":
    import sys
    path = sys.argv[1] if len(sys.argv) > 1 else "docs/config-reference.md"
    open(path, "w").write(markdown())
