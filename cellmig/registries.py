"""The registries of cellmig's physics, one per kind, each with its entry-point group.

Third-party packages add types with, in their pyproject.toml:

    [project.entry-points."cellmig.materials"]
    my_law = "my_pkg.laws:MyLaw"
"""
from cellmig.core.registry import Registry

MATERIALS = Registry("material", "cellmig.materials")
REDUCTIONS = Registry("reduction", "cellmig.reductions")
TRACTIONS = Registry("traction law", "cellmig.tractions")
FLOW_RULES = Registry("flow rule", "cellmig.flow_rules")
SUBSTRATES = Registry("substrate", "cellmig.substrates")
WRITERS = Registry("output writer", "cellmig.writers")

ALL = {"materials": MATERIALS, "reductions": REDUCTIONS, "tractions": TRACTIONS,
       "flow_rules": FLOW_RULES, "substrates": SUBSTRATES, "writers": WRITERS}


def load_builtins() -> None:
    """Import the built-in physics so that their decorators register them."""
    import cellmig.materials  # noqa: F401
    import cellmig.physics  # noqa: F401
