# The paper's Fig. 2 with the paper's scheme: what `cellmig run` without a config ran before
# the default scene asked for an accuracy (docs/accuracy.md). Its results equal that run's
# bit for bit (tests/test_default_scene.py). The scheme is given, so `--accuracy` only
# estimates and warns: P1 on 250 cells, dt = 60 s, backward Euler (edge error 3.5e-3 at
# 8 h sampled hourly, docs/accuracy-vs-speed.md).
name: homogeneous substrate, strip
domain: {type: interval, length: 500 um, cells: 250}
model:
  reduction: {type: strip}
  material: {type: neo_hookean, mu: 2.5 kPa}
  height: 6 um
  traction: {type: linear_stiffness, zeta: 1 kPa*s/um, f_ref: 0.25 kPa, xi: 0 Pa, E_ref: 8 kPa}
  flow_rule: {type: diffusion_durotaxis, kappa: 0.3 um^2/s, gamma: 0 um/(MPa*s)}
  substrate: {type: uniform, E: 20 kPa}
discretisation: {degree: 1}
time: {end: 8 h, dt: 60 s, method: beuler}
accuracy: {target: null}
output: {every: 20, checkpoint_every: 100}
