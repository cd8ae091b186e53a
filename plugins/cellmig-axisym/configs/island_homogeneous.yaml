name: circular island on a homogeneous substrate, axisymmetric
# the same scene as configs/disc_homogeneous.yaml (a 2D membrane disc of radius 250 um)
domain: {type: gmsh, file: island.geo, dim: 1, cell_size: 2 um, leading_edges: [edge]}
model:
  reduction: {type: axisymmetric, axis: axis}
  flow_rule: {type: diffusion_durotaxis, kappa: 0.3 um^2/s, gamma: 0 um/(MPa*s)}
  substrate: {type: uniform, E: 20 kPa}
time: {end: 8 h, dt: 5 min}
output: {every: 12}
