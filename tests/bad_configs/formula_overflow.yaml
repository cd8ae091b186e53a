name: a formula whose constant part is a tower of powers
model:
  substrate:
    type: formula
    expression: "9**9**9 + x"
