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

# Types of third-party packages this cellmig knows of: when one is asked for but its package
# is not installed, the error can say which package to install.
KNOWN_PROVIDERS = {
    "maxwell_neo_hookean": "cellmig-lab (pip install ./plugins/cellmig-lab)",
    "relaxation": "cellmig-lab (pip install ./plugins/cellmig-lab)",
    "saturating": "cellmig-lab (pip install ./plugins/cellmig-lab)",
}

ALL = {"materials": MATERIALS, "reductions": REDUCTIONS, "tractions": TRACTIONS,
       "flow_rules": FLOW_RULES, "substrates": SUBSTRATES, "writers": WRITERS}


for _reg in ALL.values():
    _reg.known_providers = KNOWN_PROVIDERS


def load_builtins() -> None:
    """Import the built-in physics so that their decorators register them."""
    import cellmig.materials  # noqa: F401
    import cellmig.physics  # noqa: F401
    if "vtk" not in WRITERS._entries:
        from cellmig.core.output import VTKSeries
        WRITERS.register("vtk")(VTKSeries)
