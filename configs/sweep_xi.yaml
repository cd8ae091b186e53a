# The paper's Fig. 5 (right): a sweep of xi with gamma = 0. Run it with
#   cellmig sweep configs/sweep_xi.yaml --param model.traction.xi="2 Pa","4 Pa","8 Pa"
# The gradient is linear and unbounded: at xi = 2 and 4 Pa the soft edge reaches E_s = 0 (at
# 4.6 h and 5.6 h; cellmig warns, and summary.csv says so); use clipped_linear for a gel with ends.
name: sweep of xi (gamma = 0)
domain: {type: interval, length: 500 um, cells: 250}
model:
  traction: {type: linear_stiffness, xi: 8 Pa}
  flow_rule: {type: diffusion_durotaxis, kappa: 0.3 um^2/s, gamma: 0 um/(MPa*s)}
  substrate: {type: linear, E0: 20 kPa, gradient: 57.5 kPa/mm}
time: {end: 8 h, dt: 60 s}
