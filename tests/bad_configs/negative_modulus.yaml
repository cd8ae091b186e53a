name: negative modulus
model:
  material:
    type: neo_hookean
    mu: -2.5 kPa
