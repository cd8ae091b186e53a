name: wrong units
model:
  material:
    type: neo_hookean
    mu: 2.5 um
