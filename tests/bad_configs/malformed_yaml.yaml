name: malformed
model:
  material: {type: neo_hookean
  height: 6 um
