"""Every config of configs/ and plugins/*/configs/, run with a given code checkout, and its
history.csv and profile.csv compared bit for bit with another output folder.

    python benchmarks/compare_configs.py --code DIR --out DIR [--against DIR] [--end "2 h"]

--code: a checkout of cellmig (its configs are run, its package imported through PYTHONPATH,
with this interpreter); --out: where each config's run folder goes (OUT/<config name>);
--against: a folder of earlier run folders (AGAINST/<config name>/history.csv ...) to compare
with. Outputs are shortened (time.end, fields off) so that the whole set takes minutes. Exit
status 1 when a file differs or is missing. Independent of the suite: a tool for "results
stay bit-identical" across a refactoring.
"""
from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys

FILES = ("history.csv", "profile.csv")


def configs(code: str) -> list[str]:
    return sorted(glob.glob(os.path.join(code, "configs", "*.yaml"))
                  + glob.glob(os.path.join(code, "plugins", "*", "configs", "*.yaml")))


def run(code: str, cfg: str, out: str, end: str) -> int:
    env = dict(os.environ, PYTHONPATH=code + os.pathsep + os.environ.get("PYTHONPATH", ""))
    name = os.path.splitext(os.path.basename(cfg))[0]
    with open(os.path.join(out, name + ".log"), "w") as log:
        return subprocess.run([sys.executable, "-m", "cellmig", "run", cfg, "-o", os.path.join(out, name), "--force",
                               "-q", "--set", f"time.end={end}", "--set", "output.fields=false"],
                              cwd=code, env=env, stdout=log, stderr=subprocess.STDOUT).returncode


def compare(out: str, against: str, names: list[str]) -> list[str]:
    """The files that differ (byte for byte) or are missing on either side."""
    bad = []
    for name in names:
        for f in FILES:
            a, b = os.path.join(against, name, f), os.path.join(out, name, f)
            if not os.path.exists(a) and not os.path.exists(b):
                continue
            if not (os.path.exists(a) and os.path.exists(b)):
                bad.append(f"{name}/{f}: missing in {'--against' if not os.path.exists(a) else '--out'}")
            elif open(a, "rb").read() != open(b, "rb").read():
                bad.append(f"{name}/{f}: differs")
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--code", required=True, help="the cellmig checkout to run")
    ap.add_argument("--out", required=True, help="the folder of run folders to write")
    ap.add_argument("--against", help="a folder of earlier run folders to compare with")
    ap.add_argument("--end", default="2 h", help="time.end of every run (default 2 h)")
    ap.add_argument("--no-run", action="store_true", help="compare --out as it is")
    a = ap.parse_args(argv)
    code, out = os.path.abspath(a.code), os.path.abspath(a.out)
    os.makedirs(out, exist_ok=True)
    names = []
    for cfg in configs(code):
        name = os.path.splitext(os.path.basename(cfg))[0]
        names.append(name)
        if not a.no_run:
            print(f"{name}: rc={run(code, cfg, out, a.end)}", flush=True)
    if not a.against:
        return 0
    bad = compare(out, os.path.abspath(a.against), names)
    print("\n".join(bad) if bad else f"all {len(names)} configs: {', '.join(FILES)} bit-identical")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
