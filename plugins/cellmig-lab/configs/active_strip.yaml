# The homogeneous strip with an actively contractile cell continuum: the neo-Hookean
# monolayer (2.5 kPa) plus an in-plane active tension T_a = 0.1 kPa (a line tension
# h0 T_a = 0.6 nN/um that pulls the sheet together). The law is written as an energy only,
# Psi = mu/2 (tr C - 3) + T_a (a - 1), a the basal area ratio (cellmig_lab/active.py).
name: homogeneous strip, active-tension continuum
domain: {type: interval, length: 500 um, cells: 250}
model:
  material: {type: active_tension, mu: 2.5 kPa, T_a: 0.1 kPa}
  substrate: {type: uniform, E: 20 kPa}
time: {end: 8 h, dt: 60 s}
