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


def test_architecture_examples_run():
    """docs/architecture.md: every python block, in order, in a fresh interpreter (the
    examples register types; the last block runs a scene made of them)."""
    import re
    import subprocess
    import sys
    with open(os.path.join(ROOT, "docs", "architecture.md")) as fh:
        blocks = re.findall(r"```python\n(.*?)```", fh.read(), flags=re.S)
    assert len(blocks) >= 10
    r = subprocess.run([sys.executable, "-c", "\n".join(blocks)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
