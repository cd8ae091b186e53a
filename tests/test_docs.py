"""The generated config reference stays the schema's."""
import os

from cellmig.config.reference import markdown

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_config_reference_is_current():
    with open(os.path.join(ROOT, "docs", "config-reference.md")) as fh:
        assert fh.read() == markdown(), "regenerate: python -m cellmig.config.reference docs/config-reference.md"


def test_plugin_docs_list_every_formula_function():
    import re

    from cellmig.core.expr import CONSTANTS, FUNCTIONS
    with open(os.path.join(ROOT, "docs", "plugins.md")) as fh:
        text = fh.read()
    section = text[text.index("**Formulas.**"):text.index("## 2.")]
    listed = set(re.findall(r"`(\w+)`", section))
    assert set(FUNCTIONS) | set(CONSTANTS) <= listed, sorted(set(FUNCTIONS) | set(CONSTANTS) - listed)
