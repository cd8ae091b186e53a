# A 1 mm circular island (radius 500 um, gmsh) on a clipped stiffness gradient (57.5 kPa/mm
# about 20 kPa at the centre, held at E_min = 2 kPa on the soft side beyond x = -313 um),
# hypothesis (i) (gamma > 0, xi = 0), 8 h. p = outward normal all round the edge; the mesh
# resolves the polarisation boundary layer at the edge: its thinnest width is that of the
# first step, sqrt(kappa dt) = sqrt(0.3 um^2/s * 300 s) = 9.5 um, against a cell size of 6 um.
# 1.0e5 unknowns: above the direct solver's measured threshold on 2 ranks, so the default there
# is the iterative one (docs/solvers.md). Measured: 2 ranks, 217 s wall for the 8 h (96 steps,
# 3.9 Newton and 11 Krylov iterations per step); benchmarks/studies/island_1mm.py, results in
# benchmarks/results/island_1mm.json.
# Accuracy (Richardson over 12/6/3 um and dt 5/2.5 min, docs/solvers.md): edge displacements
# to 0.25 % (space 0.17 %, time 0.07 %), the centroid's drift to 1.1 % (time 0.8 %: halve dt for it).
name: 1 mm island on a clipped gradient, hypothesis (i)
domain: {type: disc, radius: 500 um, cell_size: 6 um}
model:
  reduction: {type: membrane}
  flow_rule: {type: diffusion_durotaxis, kappa: 0.3 um^2/s, gamma: 0.01 um/(MPa*s)}
  substrate: {type: clipped_linear, E0: 20 kPa, gradient: 57.5 kPa/mm, E_min: 2 kPa, E_max: 50 kPa}
time: {end: 8 h, dt: 5 min}
output: {every: 12}
