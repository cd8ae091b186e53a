name: unsafe formula
model:
  substrate:
    type: formula
    expression: "__import__('os').system('ls')"
