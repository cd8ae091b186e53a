# The strip scene as a thin 3D slab (mixed u-Pi, Taylor-Hood P2-P1), the traction acting
# on the basal face only (a face integral): shear through the thickness. The base stays on
# the substrate (u_z = 0).
name: homogeneous strip as a thin 3D slab loaded on its base
domain: {type: box, length: 500 um, width: 10 um, height: 6 um, cells: [50, 1, 1], symmetry: [front, back]}
model:
  reduction: {type: solid, loading: basal, pressure_degree: 1}
  height: 6 um
  substrate: {type: uniform, E: 20 kPa}
discretisation: {degree: 2}
time: {end: 8 h, dt: 10 min}
output: {every: 6}
