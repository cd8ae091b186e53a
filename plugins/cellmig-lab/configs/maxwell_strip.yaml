# The homogeneous strip with a viscoelastic cell continuum: a neo-Hookean spring (2.5 kPa)
# in parallel with a Maxwell branch (2.5 kPa, tau = 1 h). Early on the monolayer is twice as
# stiff as the paper's; as junctions remodel the branch relaxes.
name: homogeneous strip, Maxwell viscoelastic continuum
domain: {type: interval, length: 500 um, cells: 250}
model:
  material: {type: maxwell_neo_hookean, mu: 2.5 kPa, mu_v: 2.5 kPa, tau: 1 h}
  substrate: {type: uniform, E: 20 kPa}
time: {end: 8 h, dt: 60 s}
