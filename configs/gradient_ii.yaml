# The paper's Fig. 4, hypothesis (ii): stiffer substrate means stronger propulsion (xi = 8 Pa), with gamma = 0 as the text says.
# Open choices: E_s = 20 kPa at the monolayer's centre, the 57.5 kPa/mm gradient of the
# Sunyer et al. gels taken as linear and unbounded over the whole run: by 8 h the monolayer
# spans E_s = 1.4 to 52 kPa (use clipped_linear for a gel with ends).
name: gradient, hypothesis (ii), gamma = 0
domain: {type: interval, length: 500 um, cells: 250}
model:
  reduction: {type: strip}
  material: {type: neo_hookean, mu: 2.5 kPa}
  height: 6 um
  traction: {type: linear_stiffness, zeta: 1 kPa*s/um, f_ref: 0.25 kPa, xi: 8 Pa, E_ref: 8 kPa}
  flow_rule: {type: diffusion_durotaxis, kappa: 0.3 um^2/s, gamma: 0 um/(MPa*s)}
  substrate: {type: linear, E0: 20 kPa, gradient: 57.5 kPa/mm, x0: 0 um}
time: {end: 8 h, dt: 60 s, method: beuler}
