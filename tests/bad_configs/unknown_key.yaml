name: unknown key
model:
  materail: {type: neo_hookean}
