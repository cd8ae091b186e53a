name: misspelt type
model:
  material: {type: neo_hooken, mu: 2.5 kPa}
