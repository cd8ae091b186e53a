name: disc on a homogeneous substrate, membrane (the axisymmetric island's 2D reference)
domain: {type: disc, radius: 250 um, cell_size: 10 um}
model:
  reduction: {type: membrane}
  flow_rule: {type: diffusion_durotaxis, kappa: 0.3 um^2/s, gamma: 0 um/(MPa*s)}
  substrate: {type: uniform, E: 20 kPa}
time: {end: 8 h, dt: 5 min}
output: {every: 12}
