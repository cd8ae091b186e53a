# The paper's Fig. 5 (left): a sweep of gamma with xi = 0. Run it with
#   cellmig sweep configs/sweep_gamma.yaml --param model.flow_rule.gamma="0.005 um/(MPa*s)","0.01 um/(MPa*s)","0.02 um/(MPa*s)"
# The centroid shifts of this sweep (about 24, 49 and 97 um at 8 h) bracket those of the
# xi sweep in sweep_xi.yaml, so the two can be compared at matched migration. The gradient is
# linear and unbounded: at gamma = 0.005 and 0.01 the soft edge reaches E_s = 0 (at 4.6 h and
# 5.7 h; cellmig warns, and summary.csv says so); use clipped_linear for a gel with ends.
name: sweep of gamma (xi = 0)
domain: {type: interval, length: 500 um, cells: 250}
model:
  traction: {type: linear_stiffness, xi: 0 Pa}
  flow_rule: {type: diffusion_durotaxis, kappa: 0.3 um^2/s, gamma: 0.01 um/(MPa*s)}
  substrate: {type: linear, E0: 20 kPa, gradient: 57.5 kPa/mm}
time: {end: 8 h, dt: 60 s}
