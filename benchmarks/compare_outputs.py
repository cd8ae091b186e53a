import sys, os, csv, numpy as np
# usage: compare_outputs.py BASE_RUNS NEW_RUNS — history.csv/profile.csv of each run folder, max relative difference
a, b = sys.argv[1], sys.argv[2]
worst = 0
for n in sorted(os.listdir(a)):
    if not os.path.isdir(os.path.join(a, n)): continue
    for f in ("history.csv", "profile.csv"):
        pa, pb = os.path.join(a, n, f), os.path.join(b, n, f)
        if not os.path.exists(pa): print(n, f, "missing in base"); continue
        if not os.path.exists(pb): print(n, f, "MISSING in new"); worst = np.inf; continue
        ra = list(csv.reader(open(pa))); rb = list(csv.reader(open(pb)))
        if ra[0] != rb[0]: print(n, f, "HEADER differs", ra[0], rb[0]); worst = np.inf; continue
        A = np.array(ra[1:], float); B = np.array(rb[1:], float)
        if A.shape != B.shape: print(n, f, "SHAPE", A.shape, B.shape); worst = np.inf; continue
        both = np.isnan(A) & np.isnan(B)
        scale = np.maximum(np.abs(A), 1.0)
        d = np.where(both, 0.0, np.abs(A - B) / scale)
        cols = [c for c in ra[0] if c not in ("newton_its",)]
        r = float(np.nanmax(np.where(np.isnan(d), np.inf, d))) if d.size else 0.0
        worst = max(worst, r)
        print(f"{n:20s} {f:12s} rows {len(A):4d}  max |diff|/max(|v|,1) = {r:.2e}")
print("WORST", worst)
