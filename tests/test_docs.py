"""The generated config reference stays the schema's."""
import os

from cellmig.config.reference import markdown

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_config_reference_is_current():
    with open(os.path.join(ROOT, "docs", "config-reference.md")) as fh:
        assert fh.read() == markdown(), "regenerate: python -m cellmig.config.reference docs/config-reference.md"
