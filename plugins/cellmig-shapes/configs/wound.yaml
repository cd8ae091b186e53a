# Gap closure: two sheets of cells 300 um long either side of a 200 um wound, a 20 um cut
# through a wide wound (symmetry on the long sides). The wound edges lead; the far ends are free.
name: wound closure
domain: {type: wound, length: 800 um, gap: 200 um, width: 20 um, cell_size: 10 um}
model:
  reduction: {type: membrane}
  substrate: {type: uniform, E: 20 kPa}
time: {end: 2 h, dt: 60 s}
output: {every: 20}
