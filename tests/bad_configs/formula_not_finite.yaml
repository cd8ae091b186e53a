name: a formula undefined on part of the domain (x < 0 on the default interval)
model:
  substrate:
    type: formula
    expression: "20 + log(x)"
