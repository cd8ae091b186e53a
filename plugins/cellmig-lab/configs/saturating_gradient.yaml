# The 57.5 kPa/mm gradient with a saturating propulsion f = f_max E/(E + E_half):
# hypothesis (ii) whose stiffness weighting weakens where the substrate is stiff.
name: gradient, saturating propulsion
domain: {type: interval, length: 500 um, cells: 250}
model:
  traction: {type: saturating, zeta: 1 kPa*s/um, f_max: 0.4 kPa, E_half: 10 kPa}
  substrate: {type: linear, E0: 20 kPa, gradient: 57.5 kPa/mm}
time: {end: 8 h, dt: 60 s}
