# A 2D monolayer where 1D cannot serve: a disc of radius 250 um (gmsh) on the 57.5 kPa/mm
# gradient, hypothesis (i). p = outward normal all round its edge; the disc drifts and
# deforms towards the stiff side (+x).
name: disc on a gradient, hypothesis (i)
domain: {type: disc, radius: 250 um, cell_size: 20 um}
model:
  reduction: {type: membrane}
  flow_rule: {type: diffusion_durotaxis, kappa: 0.3 um^2/s, gamma: 0.01 um/(MPa*s)}
  substrate: {type: linear, E0: 20 kPa, gradient: 57.5 kPa/mm}
time: {end: 8 h, dt: 5 min}
output: {every: 12}
