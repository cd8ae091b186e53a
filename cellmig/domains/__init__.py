"""The built-in domain types (registry `cellmig.registries.DOMAINS`); see `base.Domain`
for what a domain type declares."""
from .base import Domain  # noqa: F401
from . import structured, shapes  # noqa: F401  (register the built-ins)

SCENE_KEYS = ("leading_edges", "symmetry")   # the domain section's keys that are no shape parameter


def domain_of(dom: dict) -> Domain:
    """The domain type's instance for a resolved `domain` section (internal units)."""
    from cellmig.registries import DOMAINS
    cls = DOMAINS.get(dom["type"])
    return cls(**{k: v for k, v in dom.items() if k != "type" and k not in SCENE_KEYS})
