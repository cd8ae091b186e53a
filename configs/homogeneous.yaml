# The paper's Fig. 2: a strip of cells spreading on a homogeneous substrate.
# Choices the paper leaves open, stated here: initial width 500 um, duration 8 h,
# E_s = 20 kPa (irrelevant on a uniform substrate with xi = 0).
# The discretisation is not given: without a target it is the schema's default, the
# paper's scheme (P1 on 250 cells, dt = 60 s, backward Euler; configs/homogeneous_paper_scheme.yaml
# fixes it); `cellmig run configs/homogeneous.yaml --accuracy 1e-4` chooses the cheapest
# one meeting the target (docs/accuracy.md).
name: homogeneous substrate, strip
domain: {type: interval, length: 500 um}
model:
  reduction: {type: strip}
  material: {type: neo_hookean, mu: 2.5 kPa}
  height: 6 um
  traction: {type: linear_stiffness, zeta: 1 kPa*s/um, f_ref: 0.25 kPa, xi: 0 Pa, E_ref: 8 kPa}
  flow_rule: {type: diffusion_durotaxis, kappa: 0.3 um^2/s, gamma: 0 um/(MPa*s)}
  substrate: {type: uniform, E: 20 kPa}
time: {end: 8 h}
output: {every: 20, checkpoint_every: 100}
