# The strip scene as a 2D membrane: a 500 x 20 um rectangle with symmetry conditions
# (u_y = p_y = 0) on its long sides, which must reproduce the strip.
name: homogeneous strip as a membrane rectangle
domain: {type: rectangle, length: 500 um, width: 20 um, cells: [125, 4], symmetry: [bottom, top]}
model:
  reduction: {type: membrane}
  substrate: {type: uniform, E: 20 kPa}
discretisation: {degree: 1}
time: {end: 8 h, dt: 60 s}
