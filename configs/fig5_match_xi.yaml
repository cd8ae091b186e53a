# The paper's Fig. 5 matching: which xi (hypothesis ii, gamma = 0) moves the stiff-side leading
# edge as far in 8 h as gamma = 0.01 um/(MPa s) does (hypothesis i, xi = 0)? Fit it with
#   cellmig fit configs/fig5_match_xi.yaml --data configs/fig5_gamma_edge.csv --free model.traction.xi -o runs/fig5
# configs/fig5_gamma_edge.csv is x_max at 8 h of configs/gradient_i.yaml (gamma = 0.01 um/(MPa s))
# at this resolution, with a nominal 1 um standard deviation (docs/fitting.md shows how it was
# made). The answer: xi = 2.888 Pa (+- 0.058 Pa for the 1 um; docs/fitting.md), inside the range of sweep_xi.yaml.
# Same open choices as gradient_i/gradient_ii: E_s = 20 kPa at the centre, the 57.5 kPa/mm
# gradient linear and unbounded. The start value 8 Pa is hypothesis (ii)'s.
name: Fig. 5 matching, xi for the 8 h edge displacement of gamma = 0.01 um/(MPa s)
domain: {type: interval, length: 500 um, cells: 250}
model:
  reduction: {type: strip}
  material: {type: neo_hookean, mu: 2.5 kPa}
  height: 6 um
  traction: {type: linear_stiffness, zeta: 1 kPa*s/um, f_ref: 0.25 kPa, xi: 8 Pa, E_ref: 8 kPa}
  flow_rule: {type: diffusion_durotaxis, kappa: 0.3 um^2/s, gamma: 0 um/(MPa*s)}
  substrate: {type: linear, E0: 20 kPa, gradient: 57.5 kPa/mm, x0: 0 um}
time: {end: 8 h, dt: 60 s, method: beuler}
output: {every: 60}
