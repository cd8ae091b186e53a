"""The registries of cellmig's physics, one per kind, each with its entry-point group.

The built-in types register themselves when their packages are imported
(`cellmig.config.load_builtins`, a layer above: the registries import no physics).

Third-party packages add types with, in their pyproject.toml:

    [project.entry-points."cellmig.materials"]
    my_law = "my_pkg.laws:MyLaw"
"""
import os

from cellmig.core.registry import Registry, set_plugin_sources

MATERIALS = Registry("material", "cellmig.materials")
REDUCTIONS = Registry("reduction", "cellmig.reductions")
TRACTIONS = Registry("traction law", "cellmig.tractions")
FLOW_RULES = Registry("flow rule", "cellmig.flow_rules")
SUBSTRATES = Registry("substrate", "cellmig.substrates")
WRITERS = Registry("output writer", "cellmig.writers")
DOMAINS = Registry("domain", "cellmig.domains")

ALL = {"materials": MATERIALS, "reductions": REDUCTIONS, "tractions": TRACTIONS,
       "flow_rules": FLOW_RULES, "substrates": SUBSTRATES, "writers": WRITERS, "domains": DOMAINS}

# A type asked for but not installed: the error names the package whose metadata (its
# pyproject.toml's entry points) declares it, found among the plugin sources next to this
# cellmig (plugins/ of a checkout) or in CELLMIG_PLUGIN_PATH. cellmig itself names none.
PLUGIN_SOURCES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "plugins")


set_plugin_sources([PLUGIN_SOURCES])
