# The strip with a relaxing polarisation: p decays over sqrt(kappa*tau) = 13.4 um from the
# leading edges, so only a thin rim pulls.
name: homogeneous strip, polarisation with relaxation
domain: {type: interval, length: 500 um, cells: 250}
model:
  flow_rule: {type: relaxation, kappa: 0.3 um^2/s, tau: 10 min, gamma: 0 um/(MPa*s)}
  substrate: {type: uniform, E: 20 kPa}
time: {end: 8 h, dt: 60 s}
