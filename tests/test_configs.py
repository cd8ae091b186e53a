"""Every scene the project ships (configs/ and the installed plugins' configs/) resolves under
today's schema: a renamed key, a removed type or a tightened bound shows here as the file and
line that no longer load."""
import glob
import os

import pytest

from cellmig.config import load_config
from conftest import ROOT

SHIPPED = sorted(glob.glob(os.path.join(ROOT, "configs", "*.yaml"))
                 + glob.glob(os.path.join(ROOT, "plugins", "cellmig-lab", "configs", "*.yaml")))


def test_the_shipped_configs_are_found():
    names = {os.path.basename(p) for p in SHIPPED}
    assert {"homogeneous.yaml", "homogeneous_paper_scheme.yaml", "island_1mm.yaml", "maxwell_strip.yaml"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=[os.path.relpath(p, ROOT) for p in SHIPPED])
def test_a_shipped_config_resolves(path):
    cfg, _ = load_config(path, [])
    assert cfg["domain"]["type"] and cfg["time"]["end"] > 0
